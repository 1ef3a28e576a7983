"""Core speed figures (issue 2): exact solvers, distances, and the 10,000-world bench.

    .venv/bin/python benchmarks/bench_core.py            # everything (about a minute on 2 cores)
    .venv/bin/python benchmarks/bench_core.py --quick    # smaller bench, fewer repeats

Prints one table: each figure, its target where the issue sets one, and the ratio.
Times are the best of a few repeats (wall clock), after a warm-up call, so numba
compilation and imports are not counted; the bench row is one run of the real
``goalassign bench`` command (process pool, all cores), import time included.
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from scipy import ndimage
from scipy.optimize import linear_sum_assignment

from goalassign.distance import Distances
from goalassign.generate import GeneratorSpec, generate, generate_one
from goalassign.solvers import brute_force, optimal
from goalassign.world import Scenario


def best_of(fn: Callable[[], Any], repeats: int) -> float:
    fn()  # warm-up (numba, caches)
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


def big_world(k: int, size: int = 256, density: float = 0.2, seed: int = 0) -> Scenario:
    """``size``x``size`` with ``density`` random obstacles; k agents and k goals on the largest component.

    (The generator's rejection of walled-in cells makes k=2000 at 20% obstacles a very rare
    draw, so this places agents and goals on the connected free cells instead.)
    """
    rng = np.random.Generator(np.random.PCG64(seed))
    n_obs = int(round(density * size * size))
    obstacles = np.zeros(size * size, dtype=bool)
    obstacles[rng.choice(size * size, n_obs, replace=False)] = True
    obstacles = obstacles.reshape(size, size)
    labels, _ = ndimage.label(~obstacles, structure=[[0, 1, 0], [1, 1, 1], [0, 1, 0]])
    biggest = np.bincount(labels.ravel())[1:].argmax() + 1
    free = np.flatnonzero(labels.ravel() == biggest)
    cells = rng.choice(free, 2 * k, replace=False)
    rc = np.stack(np.divmod(cells, size), axis=1)
    obs = np.argwhere(obstacles)
    return Scenario.from_cells(size, rc[:k].tolist(), rc[k:].tolist(), obs.tolist())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="1,000-world bench and fewer repeats")
    ap.add_argument("--worlds", type=int, default=None, help="worlds in the bench row [10000]")
    args = ap.parse_args()
    reps = 2 if args.quick else 5
    load_start = os.getloadavg()[0]
    rows: list[tuple[str, str, str, str]] = []

    def row(name: str, value: float, target: str = "", ratio: str = "") -> None:
        rows.append((name, f"{value:.4f} s" if value < 10 else f"{value:.1f} s", target, ratio))
        print(f"  {name}: {value:.4f} s", file=sys.stderr, flush=True)

    # --- optimal vs brute force at k = 6, 8 (paper-like 20x20 worlds) ---
    for k in (6, 8):
        spec = GeneratorSpec(agents=(k, k))
        mats = [Distances(w).matrix for w in generate(spec, 20, seed=1).scenarios]
        t_opt = best_of(lambda mats=mats: [optimal(m) for m in mats], reps) / len(mats)
        t_bf = best_of(lambda mats=mats: [brute_force(m) for m in mats], max(1, reps // 2)) / len(mats)
        row(f"optimal, k={k} (per matrix)", t_opt)
        row(f"brute force, k={k} (per matrix)", t_bf, "", f"brute force / optimal = {t_bf / t_opt:.0f}x")

    # --- optimal at k = 1000, 2000 vs one scipy linear_sum_assignment on the same matrix ---
    for k in (1000, 2000):
        m = Distances(big_world(k)).matrix
        t_lsa = best_of(lambda m=m: linear_sum_assignment(m), reps)
        t_opt = best_of(lambda m=m: optimal(m), reps)
        row(f"one linear_sum_assignment, k={k}", t_lsa)
        row(f"optimal, k={k}", t_opt, "<= 2x one LSA", f"{t_opt / t_lsa:.2f}x LSA")

    # --- distances + optimal for 1000 agents on 256x256 with 20% obstacles (the scale-256 preset) ---
    sc, _ = generate_one(GeneratorSpec(size=256, agents=(1000, 1000), obstacles=None, density=0.2), 0, 0)
    t_d = best_of(lambda: Distances(sc), max(1, reps // 2))
    t_all = best_of(lambda: optimal(Distances(sc).matrix), max(1, reps // 2))
    row("distances, 1000 agents, 256x256, 20% obstacles", t_d)
    row("distances + optimal, same world", t_all, "< 2 s", f"{t_all / 2:.2f} of target")

    # --- the bench: paper worlds x {optimal, min-sum, random, greedy}, reference simulation, all cores ---
    worlds = args.worlds or (1000 if args.quick else 10000)
    exe = Path(sys.executable).with_name("goalassign")
    cmd = [str(exe), "bench", "--worlds", str(worlds), "--strategies", "optimal,min-sum,random,greedy"]
    t = time.perf_counter()
    out = subprocess.run(cmd, capture_output=True, text=True, check=True)
    t_bench = time.perf_counter() - t
    target = 20.0 * worlds / 10000
    row(f"goalassign bench --worlds {worlds} (4 strategies, {os.cpu_count()} cores)", t_bench,
        f"< {target:.0f} s", f"{t_bench / target:.2f} of target")

    print(f"\nmachine: {os.cpu_count()} cores, {platform.processor() or platform.machine()}, "
          f"Python {platform.python_version()}, numpy {np.__version__}; "
          f"1-min load average {load_start:.1f} at the start, {os.getloadavg()[0]:.1f} at the end "
          "(other processes on the machine slow every figure, the bench row most)\n")
    widths = [max(len(r[i]) for r in [("figure", "time", "target", "ratio"), *rows]) for i in range(4)]
    for r in [("figure", "time", "target", "ratio"), tuple("-" * w for w in widths), *rows]:
        print("  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)))
    print("\n" + out.stdout.strip())


if __name__ == "__main__":
    main()
