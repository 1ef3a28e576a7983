"""Does SmolLM2-135M rank better than Random when its rankings come from log-probabilities?

    .venv/bin/python benchmarks/bench_logprobs.py               # 30 paper worlds (seed 0)
    .venv/bin/python benchmarks/bench_logprobs.py --worlds 10

The embedded model (llama-cpp backend, 1 generation thread), template compact,
``ranking_method: logprobs``, rank once: one call per agent, one forward pass
each, no generated text. Every row is the t=0 assignment scored statically (the
largest BFS distance, as the paper scored Random), on the same worlds:

* ``llm-logprobs``: the model's next-token order of the free letters;
* ``random``: the paper's Random row (a seeded uniform permutation per agent);
* ``greedy-once`` and ``optimal`` for scale.

Prints each row's mean makespan with a 95% t-interval and the paired
difference llm-logprobs - random per world with t and bootstrap 95% intervals
(a negative difference means the model beats Random). Answers are not cached.
Writes benchmarks/logprobs.json.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--worlds", type=int, default=30)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=HERE / "logprobs.json")
    args = ap.parse_args()
    os.environ.setdefault("GOALASSIGN_LLAMA_THREADS", "1")

    import numpy as np

    import goalassign as ga
    from goalassign.stats import bootstrap_ci, t_ci

    worlds = ga.generate("paper", count=args.worlds, seed=args.seed).scenarios
    rows = {
        "llm-logprobs": ga.StrategySpec(policy="llm", template="compact", ranking="once", execution="static",
                                        ranking_method="logprobs"),
        "random": ga.StrategySpec(policy="random"),
        "greedy-once": ga.StrategySpec(policy="greedy", ranking="once", execution="static"),
        "optimal": ga.StrategySpec(policy="optimal"),
    }
    rt = ga.Runtime(use_cache=False)
    makespans: dict[str, list[int]] = {name: [] for name in rows}
    calls = 0
    llm_seconds = 0.0
    firsts: dict[str, int] = {}
    t0 = time.perf_counter()
    for i, w in enumerate(worlds):
        d = ga.Distances(w)
        for name, spec in rows.items():
            res = ga.run_strategy(w, spec, seed=i, distances=d, runtime=rt)
            makespans[name].append(res.makespan)
            if name == "llm-logprobs":
                calls += int(res.stats["calls"])
                llm_seconds += float(res.stats["llm_seconds"])
                for c in res.calls:
                    if c.ranking:
                        firsts[c.ranking[0]] = firsts.get(c.ranking[0], 0) + 1
        print(f"{i + 1}/{len(worlds)} worlds, {time.perf_counter() - t0:.0f} s", flush=True)
    diff = np.array(makespans["llm-logprobs"]) - np.array(makespans["random"])
    out = {
        "worlds": len(worlds), "seed": args.seed, "model": "SmolLM2-135M-Instruct Q4_1 (llama-cpp)",
        "template": "compact", "calls": calls, "seconds_per_call": round(llm_seconds / max(calls, 1), 3),
        "first_choice_letters": dict(sorted(firsts.items())),
        "rows": {name: t_ci(v).as_dict() for name, v in makespans.items()},
        "llm_minus_random": {"t": t_ci(diff).as_dict(), "bootstrap": bootstrap_ci(diff).as_dict()},
        "wall_s": round(time.perf_counter() - t0, 1),
    }
    args.out.write_text(json.dumps(out, indent=2) + "\n")
    for name, ci in out["rows"].items():
        print(f"{name:14s} {ci['mean']:6.2f}  [{ci['ci_low']:.2f}, {ci['ci_high']:.2f}]")
    t = out["llm_minus_random"]["t"]
    b = out["llm_minus_random"]["bootstrap"]
    print(f"llm - random   {t['mean']:+6.2f}  t [{t['ci_low']:+.2f}, {t['ci_high']:+.2f}]  "
          f"bootstrap [{b['ci_low']:+.2f}, {b['ci_high']:+.2f}]  ({calls} calls, {out['seconds_per_call']} s/call)")


if __name__ == "__main__":
    main()
