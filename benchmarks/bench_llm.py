"""Calls per second of the embedded model on the main job's stand-in workload (issue 8, item 10).

    .venv/bin/python benchmarks/bench_llm.py             # both configurations, 12 steps each
    .venv/bin/python benchmarks/bench_llm.py --steps 30

The workload is what `goalassign run experiments/paper.yaml` runs without an API key:
SmolLM2-135M (llama-cpp, 2 threads), the compact template, a 64-token cap, rank every
step, on the worlds w00009 (3 agents) and w00011 (2 agents) of the paper preset,
seed 0. Two configurations run one after the other, each in a fresh process (so the
model and its caches start cold), alternating worlds call by call as the run's two
LLM threads do:

* before: the 0.1 compact template (agent number first, so no two calls share more
  than the chat header) and no prompt cache (GOALASSIGN_LLAMA_CACHE_MB=0);
* after: today's compact template (world first, agent last) and llama-cpp-python's
  LlamaRAMCache (256 MB).

Answers are not cached (every call reaches the model); the step count is capped so
both configurations make about the same number of calls. Prints calls, prompt
tokens, seconds and calls/s of each and the ratio. The machine is shared and noisy:
read the ratio, not the absolute figures.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def worker(template: str, steps: int) -> dict[str, float]:
    import threading

    import goalassign as ga
    from goalassign.runtime import Runtime

    worlds = ga.generate("paper", count=12, seed=0).scenarios
    spec = ga.StrategySpec(policy="llm", backend="llama-cpp", template=template, max_tokens=64,
                           ranking="every-step", max_steps=steps, name="stand-in")
    results: list[ga.EpisodeResult] = []
    t0 = time.perf_counter()
    threads = [threading.Thread(target=lambda w=w: results.append(
        ga.run_strategy(w, spec, runtime=Runtime(use_cache=False)))) for w in (worlds[9], worlds[11])]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    seconds = time.perf_counter() - t0
    calls = sum(r.stats["calls"] for r in results)
    tokens = sum(r.stats["prompt_tokens"] for r in results)
    return {"calls": calls, "prompt_tokens": tokens, "seconds": seconds, "calls_per_s": calls / seconds}


def run(config: str, steps: int) -> dict[str, float]:
    env = dict(os.environ)
    if config == "before":
        env["GOALASSIGN_LLAMA_CACHE_MB"] = "0"
        template = str(HERE / "compact-0.1.j2")
    else:
        env.pop("GOALASSIGN_LLAMA_CACHE_MB", None)
        template = "compact"
    out = subprocess.run([sys.executable, __file__, "--worker", template, "--steps", str(steps)],
                         env=env, capture_output=True, text=True, check=True)
    return dict(json.loads(out.stdout.strip().splitlines()[-1]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=12)
    ap.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        print(json.dumps(worker(args.worker, args.steps)))
        return
    rows = {c: run(c, args.steps) for c in ("before", "after")}
    print(f"{'config':8} {'calls':>6} {'prompt tok':>11} {'seconds':>8} {'calls/s':>8}")
    for c, r in rows.items():
        print(f"{c:8} {r['calls']:6.0f} {r['prompt_tokens']:11.0f} {r['seconds']:8.1f} {r['calls_per_s']:8.2f}")
    print(f"after / before, calls per second: {rows['after']['calls_per_s'] / rows['before']['calls_per_s']:.2f}x")


if __name__ == "__main__":
    main()
