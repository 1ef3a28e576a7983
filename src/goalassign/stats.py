"""Small statistics helpers: means with confidence intervals."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy import stats as _st


@dataclass(frozen=True)
class MeanCI:
    mean: float
    low: float
    high: float
    n: int

    def as_dict(self) -> dict[str, float | int]:
        return {"mean": self.mean, "ci_low": self.low, "ci_high": self.high, "n": self.n}


def _degenerate(x: np.ndarray) -> MeanCI | None:
    """The interval of an empty or one-element sample (no spread to estimate)."""
    if x.size == 0:
        return MeanCI(float("nan"), float("nan"), float("nan"), 0)
    if x.size == 1:
        m = float(x[0])
        return MeanCI(m, m, m, 1)
    return None


def t_ci(values: Sequence[float] | np.ndarray, level: float = 0.95) -> MeanCI:
    """Mean with a Student-t confidence interval."""
    x = np.asarray(values, dtype=float).ravel()
    if (d := _degenerate(x)) is not None:
        return d
    n = int(x.size)
    m = float(x.mean())
    se = float(x.std(ddof=1) / np.sqrt(n))
    half = float(_st.t.ppf(0.5 + level / 2, n - 1) * se)
    return MeanCI(m, m - half, m + half, n)


def bootstrap_ci(
    values: Sequence[float] | np.ndarray, level: float = 0.95, n_boot: int = 10_000, seed: int = 0
) -> MeanCI:
    """Mean with a percentile bootstrap interval (seeded, so reports are reproducible).

    Resamples are drawn in blocks so memory stays bounded for large samples.
    """
    x = np.asarray(values, dtype=float).ravel()
    if (d := _degenerate(x)) is not None:
        return d
    n = int(x.size)
    rng = np.random.Generator(np.random.PCG64(seed))
    block = max(1, min(n_boot, 2_000_000 // n))
    means = np.empty(n_boot)
    for start in range(0, n_boot, block):
        stop = min(n_boot, start + block)
        means[start:stop] = x[rng.integers(0, n, size=(stop - start, n))].mean(axis=1)
    lo, hi = np.quantile(means, [0.5 - level / 2, 0.5 + level / 2])
    return MeanCI(float(x.mean()), float(lo), float(hi), n)
