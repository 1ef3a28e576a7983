"""Scale benchmark: 256x256 worlds (20% random obstacles) as the number of agents grows.

Times, per k: BFS distance fields, the Optimal (bottleneck) solver, Greedy with the
reference step simulation, MAPF execution (LaCAM and PIBT, checked by our plan
checker) of the Optimal assignment, and the three decentralized protocols (with their message
counts). Prints a table, writes ``scale.json`` and plots how cost grows with k to
``scale.png`` (both beside this file unless ``--out`` says otherwise).

    python benchmarks/bench_scale.py                 # k = 10, 100, 1000; 2 worlds each
    python benchmarks/bench_scale.py --ks 10,100 --worlds 1
    python benchmarks/bench_scale.py --solve-curve   # `goalassign solve` up to k=10,000 on 512x512

``--solve-curve`` times ``goalassign solve`` (the whole command, in a fresh
process) and its peak memory for k = 100 ... 10,000 on 512x512 with 20% random
obstacles (agents and goals on the largest connected component), beside scipy's
csgraph BFS + one ``linear_sum_assignment`` where that baseline's dense
k x N^2 float64 distances fit in 4 GiB; writes ``solve_scale.json`` and
``solve_scale.png`` (time and peak memory against k, log axes).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path
from typing import Any

import numpy as np

from goalassign import StrategySpec, run_strategy
from goalassign.distance import Distances
from goalassign.generate import GeneratorSpec, generate_one
from goalassign.mapf import check_plan, plan_paths
from goalassign.policies.decentralized import auction, bottleneck, cbaa
from goalassign.solvers import optimal


def _timed(fn: Any, *args: Any, **kw: Any) -> tuple[Any, float]:
    t = time.perf_counter()
    out = fn(*args, **kw)
    return out, time.perf_counter() - t


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def run(ks: list[int], worlds: int, size: int, density: float, max_steps: int, protocols_up_to: int,
        seed: int) -> list[dict[str, Any]]:
    rows: list[dict[str, Any]] = []
    for k in ks:
        spec = GeneratorSpec(size=size, agents=(k, k), obstacles=None, density=density)
        for w in range(worlds):
            (sc, rejected), t_gen = _timed(generate_one, spec, seed, w)
            dist, t_dist = _timed(Distances, sc)
            opt, t_opt = _timed(optimal, dist.matrix)
            greedy, t_greedy = _timed(
                run_strategy, sc, StrategySpec(policy="greedy", execution="reference", max_steps=max_steps),
                distances=dist,
            )
            plan, t_mapf = _timed(plan_paths, sc, opt.goal_of.tolist(), dist, solver="lacam", max_steps=max_steps)
            pibt, t_pibt = _timed(plan_paths, sc, opt.goal_of.tolist(), dist, solver="pibt", max_steps=max_steps)
            for p in (plan, pibt):
                if not p.failed:  # plan_paths has checked it already; check once more, loudly
                    assert check_plan(sc, opt.goal_of.tolist(), p.paths) == []
            row: dict[str, Any] = {
                "k": k, "world": w, "rejected_draws": rejected,
                "t_generate": t_gen, "t_distances": t_dist, "t_optimal": t_opt,
                "t_greedy_sim": t_greedy, "t_mapf": t_mapf,
                "optimal_makespan": opt.makespan, "optimal_sum": opt.sum_of_costs,
                "greedy_static": greedy.static_makespan, "greedy_makespan": greedy.makespan,
                "greedy_failed": greedy.failed, "greedy_sum": greedy.sum_of_costs,
                "mapf_makespan": None if plan.failed else plan.makespan,
                "mapf_sum": plan.sum_of_costs, "mapf_failed": plan.failed, "mapf_error": plan.error,
                "t_pibt": t_pibt, "pibt_makespan": None if pibt.failed else pibt.makespan,
                "pibt_sum": pibt.sum_of_costs, "pibt_failed": pibt.failed,
            }
            if k <= protocols_up_to:
                for name, fn in (("auction", auction), ("cbaa", cbaa), ("bottleneck", bottleneck)):
                    (res, msgs, rounds), t = _timed(fn, dist.matrix)
                    row[f"t_{name}"] = t
                    row[f"{name}_messages"] = msgs
                    row[f"{name}_rounds"] = rounds
                    row[f"{name}_makespan"] = res.makespan
                    row[f"{name}_sum"] = res.sum_of_costs
            rows.append(row)
            print(f"  k={k} world {w}: done in {sum(v for key, v in row.items() if key.startswith('t_')):.1f} s",
                  flush=True)
    return rows


def _mean(rows: list[dict[str, Any]], key: str) -> float | None:
    vals = [r[key] for r in rows if r.get(key) is not None]
    return float(np.mean(vals)) if vals else None


def table(rows: list[dict[str, Any]]) -> str:
    cols = [
        ("k", "k", "{:.0f}"),
        ("distances s", "t_distances", "{:.2f}"),
        ("optimal s", "t_optimal", "{:.3f}"),
        ("greedy+sim s", "t_greedy_sim", "{:.2f}"),
        ("lacam s", "t_mapf", "{:.2f}"),
        ("pibt s", "t_pibt", "{:.2f}"),
        ("auction s", "t_auction", "{:.2f}"),
        ("cbaa s", "t_cbaa", "{:.3f}"),
        ("bottleneck s", "t_bottleneck", "{:.2f}"),
        ("opt mk", "optimal_makespan", "{:.1f}"),
        ("greedy mk", "greedy_makespan", "{:.1f}"),
        ("lacam mk", "mapf_makespan", "{:.1f}"),
        ("pibt mk", "pibt_makespan", "{:.1f}"),
        ("opt sum", "optimal_sum", "{:.0f}"),
        ("lacam sum", "mapf_sum", "{:.0f}"),
        ("pibt sum", "pibt_sum", "{:.0f}"),
        ("auction msgs", "auction_messages", "{:.0f}"),
        ("cbaa msgs", "cbaa_messages", "{:.0f}"),
        ("bottleneck msgs", "bottleneck_messages", "{:.0f}"),
    ]
    ks = sorted({r["k"] for r in rows})
    lines = [[c[0] for c in cols]]
    for k in ks:
        mine = [r for r in rows if r["k"] == k]
        line = []
        for _, key, fmt in cols:
            v = _mean(mine, key)
            line.append("-" if v is None else fmt.format(v))
        heads = [c[0] for c in cols]
        for head, key in (("greedy mk", "greedy_failed"), ("lacam mk", "mapf_failed"), ("pibt mk", "pibt_failed")):
            fails = sum(bool(r[key]) for r in mine)
            if fails:
                line[heads.index(head)] += f" ({fails} fail)"
        lines.append(line)
    widths = [max(len(r[i]) for r in lines) for i in range(len(cols))]
    out = ["  ".join(c.rjust(w) for c, w in zip(r, widths, strict=True)) for r in lines]
    out.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(out)


def plot(rows: list[dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ks = sorted({r["k"] for r in rows})

    def series(key: str) -> list[float]:
        return [(_mean([r for r in rows if r["k"] == k], key) or float("nan")) for k in ks]

    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    ax = axes[0]
    for key, label in (("optimal_makespan", "Optimal (static)"), ("mapf_makespan", "Optimal + MAPF (LaCAM)"),
                       ("pibt_makespan", "Optimal + MAPF (PIBT)"),
                       ("greedy_static", "Greedy (static, t=0 assignment)"),
                       ("greedy_makespan", "Greedy (reference sim)")):
        ax.plot(ks, series(key), marker="o", label=label)
    ax.set(xscale="log", xlabel="agents k", ylabel="makespan (steps)", title="Makespan vs k (256x256)")
    ax.legend(fontsize=8)
    ax = axes[1]
    for key, label in (("optimal_sum", "Optimal (static)"), ("mapf_sum", "Optimal + MAPF (LaCAM)"),
                       ("pibt_sum", "Optimal + MAPF (PIBT)"),
                       ("auction_sum", "Auction = min-sum (static)")):
        ax.plot(ks, series(key), marker="o", label=label)
    ax.set(xscale="log", yscale="log", xlabel="agents k", ylabel="sum of costs", title="Sum of costs vs k")
    ax.legend(fontsize=8)
    ax = axes[2]
    for key, label in (("t_distances", "BFS distances"), ("t_optimal", "Optimal solver"),
                       ("t_greedy_sim", "Greedy + reference sim"), ("t_mapf", "MAPF (LaCAM)"),
                       ("t_pibt", "MAPF (PIBT)"),
                       ("t_auction", "auction"), ("t_cbaa", "CBAA"), ("t_bottleneck", "bottleneck")):
        ax.plot(ks, series(key), marker="o", label=label)
    ax.set(xscale="log", yscale="log", xlabel="agents k", ylabel="seconds", title="Time vs k")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


_SOLVE_CHILD = """
import resource, sys, time
from goalassign.cli import main
t = time.perf_counter()
try:
    main(["solve", sys.argv[1], "--json"])
except SystemExit as exc:
    assert not exc.code, exc.code
print(time.perf_counter() - t, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, file=sys.stderr)
"""

_BASELINE_CHILD = """
import resource, sys, time
import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import shortest_path
from goalassign.world import load_scenario
sc = load_scenario(sys.argv[1])
t = time.perf_counter()
n = sc.size
free = ~sc.obstacles
idx = np.arange(n * n).reshape(n, n)
v, h = free[:-1, :] & free[1:, :], free[:, :-1] & free[:, 1:]
a = np.concatenate([idx[:-1, :][v], idx[:, :-1][h]])
b = np.concatenate([idx[1:, :][v], idx[:, 1:][h]])
graph = coo_matrix((np.ones(a.size), (a, b)), shape=(n * n, n * n)).tocsr()
d = shortest_path(graph, directed=False, unweighted=True, indices=sc.goals[:, 0] * n + sc.goals[:, 1])
m = d[:, sc.agents[:, 0] * n + sc.agents[:, 1]].T
linear_sum_assignment(np.where(np.isinf(m), 1e9, m))
print(time.perf_counter() - t, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, file=sys.stderr)
"""


def _child(code: str, path: Path) -> tuple[float, float, float]:
    """(wall seconds of the process, seconds it reports, its peak RSS in MiB)."""
    import subprocess
    import sys

    t = time.perf_counter()
    res = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True, text=True, check=True)
    wall = time.perf_counter() - t
    inner, rss = (float(x) for x in res.stderr.strip().splitlines()[-1].split())
    return wall, inner, rss


def solve_curve(ks: list[int], size: int, density: float, seed: int, out: Path) -> list[dict[str, Any]]:
    """``goalassign solve`` (optimal) time and peak memory against k, beside the scipy baseline."""
    import sys
    import tempfile

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from bench_speed import _big_world
    from goalassign.world import save_scenario

    rows: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory() as tmp:
        for k in ks:
            path = save_scenario(_big_world(k, size, density, seed), Path(tmp) / f"k{k}.json")
            wall, inner, rss = _child(_SOLVE_CHILD, path)
            row: dict[str, Any] = {"k": k, "solve_wall_s": wall, "solve_s": inner, "solve_peak_mib": rss}
            if k * size * size * 8 <= 4 * 2**30:
                b_wall, b_inner, b_rss = _child(_BASELINE_CHILD, path)
                row.update(baseline_s=b_inner, baseline_peak_mib=b_rss)
            rows.append(row)
            print(json.dumps(row), flush=True)
    plot_solve(rows, out / "solve_scale.png", size)
    return rows


def plot_solve(rows: list[dict[str, Any]], path: Path, size: int) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4.2))
    for ax, (ours, base, label) in zip(axes, (("solve_wall_s", "baseline_s", "seconds"),
                                              ("solve_peak_mib", "baseline_peak_mib", "peak memory (MiB)")),
                                       strict=True):
        ax.plot([r["k"] for r in rows], [r[ours] for r in rows], marker="o", label="goalassign solve (optimal)")
        have = [r for r in rows if base in r]
        ax.plot([r["k"] for r in have], [r[base] for r in have], marker="s",
                label="scipy csgraph BFS + linear_sum_assignment")
        ax.set(xscale="log", yscale="log", xlabel="agents k", ylabel=label,
               title=f"{label} vs k ({size}x{size}, 20% obstacles)")
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ks", default="10,100,1000", help="comma-separated numbers of agents")
    ap.add_argument("--worlds", type=int, default=2, help="worlds per k")
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--density", type=float, default=0.2)
    ap.add_argument("--max-steps", type=int, default=1000)
    ap.add_argument("--protocols-up-to", type=int, default=1000, help="run the decentralized protocols up to this k")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parent)
    ap.add_argument("--solve-curve", action="store_true",
                    help="only `goalassign solve` against k (up to 10,000, 512x512) with its peak memory")
    args = ap.parse_args()
    if args.solve_curve:
        ks = [int(x) for x in args.ks.split(",")] if args.ks != "10,100,1000" else [100, 1000, 3000, 10000]
        size = args.size if args.size != 256 else 512
        machine = {"nproc": os.cpu_count(), "cpu": cpu_model(), "python": platform.python_version(),
                   "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "load_1min": os.getloadavg()[0]}
        rows = solve_curve(ks, size, args.density, args.seed, args.out)
        (args.out / "solve_scale.json").write_text(json.dumps({"machine": machine, "size": size, "rows": rows},
                                                              indent=1) + "\n")
        print(f"wrote {args.out / 'solve_scale.json'} and {args.out / 'solve_scale.png'}")
        return
    ks = [int(x) for x in args.ks.split(",") if x.strip()]
    machine = {"nproc": os.cpu_count(), "cpu": cpu_model(), "python": platform.python_version(),
               "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())}
    print(f"{args.size}x{args.size}, density {args.density}, {args.worlds} world(s) per k, "
          f"max_steps {args.max_steps}; {machine['nproc']} cores, {machine['cpu']}, {machine['date']}")
    rows = run(ks, args.worlds, args.size, args.density, args.max_steps, args.protocols_up_to, args.seed)
    print(table(rows))
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "scale.json").write_text(json.dumps({"machine": machine, "args": {k: str(v) for k, v in vars(args).items()},
                                                     "rows": rows}, indent=1) + "\n")
    plot(rows, args.out / "scale.png")
    print(f"wrote {args.out / 'scale.json'} and {args.out / 'scale.png'}")


if __name__ == "__main__":
    main()
