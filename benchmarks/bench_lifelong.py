"""Speed of dynamic worlds: 100 paper worlds x greedy with a lifelong stream of 20 goals, with full information
and with --view-radius 3 (issue 10).

    .venv/bin/python benchmarks/bench_lifelong.py [--worlds 100]

Greedy, rank every step, reference execution (goalassign.dynamic), on the
worlds of seed 0:

* ``lifelong preset``: the ``lifelong`` worlds, each a paper world with its 20
  ``add_goal`` events in the scenario (as ``goalassign generate --preset
  lifelong`` writes them);
* ``paper + stream_goals 20``: the paper worlds with the strategy option
  ``stream_goals: 20`` (the stream is drawn inside each episode);
* ``lifelong, view radius 3``: the lifelong worlds with ``view_radius: 3``,
  goals seen (learnt when in view) and goals known (as soon as they appear);
* ``paper, static`` for scale (the compiled kernel runs it).

Times are the best of 3 runs after a warm-up, with the t=0 distances built
outside the timer (as the bench and the runner do), and once more end to end
(world generation and distances inside the timer). Prints seconds, the machine's
load and the rows' means (makespan, service time, throughput, failures).
"""

from __future__ import annotations

import argparse
import os
import time
from typing import Any

from bench_scale import cpu_model  # benchmarks/ is on sys.path when a script here runs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--worlds", type=int, default=100)
    args = parser.parse_args()

    import numpy as np

    import goalassign as ga

    n = args.worlds
    lifelong = [(w, ga.Distances(w)) for w in ga.generate("lifelong", count=n, seed=0).scenarios]
    paper = [(w, ga.Distances(w)) for w in ga.generate("paper", count=n, seed=0).scenarios]
    greedy = ga.StrategySpec(policy="greedy")
    rows: dict[str, tuple[list[Any], ga.StrategySpec]] = {
        "lifelong preset": (lifelong, greedy),
        "paper + stream_goals 20": (paper, ga.StrategySpec(policy="greedy", stream_goals=20)),
        "lifelong, view radius 3": (lifelong, ga.StrategySpec(policy="greedy", view_radius=3)),
        "lifelong, radius 3, known": (lifelong, ga.StrategySpec(policy="greedy", view_radius=3, goals_known=True)),
        "paper, static": (paper, greedy),
    }
    print(f"{n} worlds, seed 0; {cpu_model()}, {os.cpu_count()} cores, load {os.getloadavg()[0]:.2f}")
    for name, (worlds, spec) in rows.items():
        ga.run_strategy(worlds[0][0], spec, distances=worlds[0][1])  # warm-up (compilation)
        best = float("inf")
        results: list[Any] = []
        for _ in range(3):
            t0 = time.perf_counter()
            results = [ga.run_strategy(w, spec, seed=i, distances=d) for i, (w, d) in enumerate(worlds)]
            best = min(best, time.perf_counter() - t0)
        mk = np.mean([r.makespan for r in results])
        fails = sum(r.failed for r in results)
        line = f"{name:26s} {best:6.2f} s   mean makespan {mk:6.2f}   failed {fails:3d}"
        if "service_mean" in results[0].stats:
            svc = np.mean([r.stats["service_mean"] for r in results if r.stats["service_mean"] is not None])
            thr = np.mean([r.stats["throughput_100"] for r in results])
            line += f"   service mean {svc:5.2f}   throughput {thr:5.2f}/100 steps"
        print(line)
    t0 = time.perf_counter()
    for i, w in enumerate(ga.generate("lifelong", count=n, seed=0).scenarios):
        ga.run_strategy(w, greedy, seed=i)
    print(f"{'lifelong, end to end':26s} {time.perf_counter() - t0:6.2f} s   (generation and distances included)")
    print(f"load after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
