"""Speed of partial observability: 100 paper worlds x greedy with --view-radius 3 (issue 10).

    .venv/bin/python benchmarks/bench_views.py

Greedy, rank every step, reference execution, on the 100 paper worlds of seed 0,
for view radius 3 (goals seen, and goals known), and full information for
scale (which the compiled kernel runs). Times are the best of 3 runs after a
warm-up, with distances built outside the timer. Prints seconds and mean
makespans.
"""

from __future__ import annotations

import time


def main() -> None:
    import goalassign as ga

    worlds = [(w, ga.Distances(w)) for w in ga.generate("paper", count=100, seed=0).scenarios]
    rows = {
        "greedy, full information": ga.StrategySpec(policy="greedy"),
        "greedy, view radius 3": ga.StrategySpec(policy="greedy", view_radius=3),
        "greedy, view radius 3, goals known": ga.StrategySpec(policy="greedy", view_radius=3, goals_known=True),
    }
    for name, spec in rows.items():
        ga.run_strategy(worlds[0][0], spec, distances=worlds[0][1])  # warm-up (compilation)
        best = float("inf")
        mean = 0.0
        for _ in range(3):
            t0 = time.perf_counter()
            ms = [ga.run_strategy(w, spec, distances=d).makespan for w, d in worlds]
            best = min(best, time.perf_counter() - t0)
            mean = sum(ms) / len(ms)
        print(f"{name:36s} {best:6.2f} s   mean makespan {mean:.2f}")


if __name__ == "__main__":
    main()
