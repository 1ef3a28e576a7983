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

    def fmt(self, digits: int = 2) -> str:
        if self.n == 0:
            return "-"
        if self.n == 1 or self.low == self.high:
            return f"{self.mean:.{digits}f}"
        half = (self.high - self.low) / 2
        return f"{self.mean:.{digits}f} ± {half:.{digits}f}"

    def as_dict(self) -> dict[str, float | int]:
        return {"mean": self.mean, "ci_low": self.low, "ci_high": self.high, "n": self.n}


def t_ci(values: Sequence[float] | np.ndarray, level: float = 0.95) -> MeanCI:
    """Mean with a Student-t confidence interval."""
    x = np.asarray(values, dtype=float)
    n = int(x.size)
    if n == 0:
        return MeanCI(float("nan"), float("nan"), float("nan"), 0)
    m = float(x.mean())
    if n == 1:
        return MeanCI(m, m, m, 1)
    se = float(x.std(ddof=1) / np.sqrt(n))
    half = float(_st.t.ppf(0.5 + level / 2, n - 1) * se)
    return MeanCI(m, m - half, m + half, n)


def bootstrap_ci(
    values: Sequence[float] | np.ndarray, level: float = 0.95, n_boot: int = 10_000, seed: int = 0
) -> MeanCI:
    """Mean with a percentile bootstrap interval (seeded, so reports are reproducible)."""
    x = np.asarray(values, dtype=float)
    n = int(x.size)
    if n == 0:
        return MeanCI(float("nan"), float("nan"), float("nan"), 0)
    m = float(x.mean())
    if n == 1:
        return MeanCI(m, m, m, 1)
    rng = np.random.Generator(np.random.PCG64(seed))
    idx = rng.integers(0, n, size=(n_boot, n))
    means = x[idx].mean(axis=1)
    lo, hi = np.quantile(means, [0.5 - level / 2, 0.5 + level / 2])
    return MeanCI(m, float(lo), float(hi), n)
