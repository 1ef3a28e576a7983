"""Speed of lifelong worlds: dynamic worlds (issue 10), and LoRR problems with PIBT (issue 20).

    .venv/bin/python benchmarks/bench_lifelong.py [--worlds 100]                 # --part dynamic (the default)
    .venv/bin/python benchmarks/bench_lifelong.py --part pibt                    # PIBT step: ours vs pymapf's
    .venv/bin/python benchmarks/bench_lifelong.py --part fields                  # the field cache on the warehouse
    .venv/bin/python benchmarks/bench_lifelong.py --part lorr [--problem P.json] [--schedulers a,b] [--horizon H]

``--part lorr`` runs LoRR problems (goalassign.lorr, goalassign.lifelong): each
problem x scheduler is one row with tasks finished, throughput, service times,
idle agent-steps, conflicts, the mean and largest step time, the run's seconds
and the process's peak memory so far (run one problem and one scheduler per
call for a clean peak). Without ``--problem`` it runs the three test problems
(maze 40, random 400, room 150 robots) and the warehouse (2,500 robots); the
maze problem also runs each scheduler's task pool under execution ``reference``
(the paper's rules: collisions counted, free robots off the board) and its
one-shot goals (``goalassign.lorr``) under the paper's reference rules (greedy,
optimal) and under execution ``pibt`` (optimal), with a 1,000-step limit. The first step of a run computes the fields of every revealed
task (the warehouse: about 3,800 BFS fields) and, for optimal, solves the
2,500 x 3,750 bottleneck assignment; it is counted in the mean.

``--part pibt`` times one PIBT step for 2,500 robots on the warehouse map, each
heading for the first errand of its first task: this project's compiled kernel
(goalassign.pibt, 50 steps after a warm-up) against pymapf's pure-Python
``pibt_step`` (3 steps, our distance fields as its oracle).

``--part fields`` times the field cache on the warehouse map: the 352 distinct
first errands, then 1,000 later errands, with the bytes held.

``--part big`` builds a seeded sortation warehouse (:func:`big_problem`: 1,600 x
1,600, 2.1 million free cells, 256 stations), puts 10,000 robots on it (``--robots``,
``--side``), and runs ``--steps`` (200) lorr-greedy PIBT steps with a field cache of
``--cache-gib`` (4 GiB), counting conflicts on every step; it prints the seconds
(set-up, first step, the others), the peak resident memory (``getrusage``), the
conflicts, the tasks finished, and the field cache's line (limit in bytes, fields
computed and evicted, BFS seconds).

``--part dynamic``: greedy, rank every step, reference execution (goalassign.dynamic), on the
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
import resource
import time
from pathlib import Path
from typing import Any

from bench_scale import cpu_model  # benchmarks/ is on sys.path when a script here runs

ROOT = Path(__file__).resolve().parents[1]
WAREHOUSE = ROOT / "benchmarks" / "data" / "lorr" / "warehouse.domain" / "fulfill-example_2500.json"
TEST_PROBLEMS = [ROOT / "tests" / "data" / "lorr" / d for d in (
    "maze.domain/maze-example_40.json", "random.domain/random-example_400.json", "room.domain/room-example_150.json")]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--part", choices=["dynamic", "pibt", "fields", "lorr", "big"], default="dynamic")
    parser.add_argument("--worlds", type=int, default=100, help="dynamic: number of worlds")
    parser.add_argument("--problem", type=Path, action="append", help="lorr: a LoRR problem (repeatable)")
    parser.add_argument("--schedulers", default="lorr-greedy,optimal", help="lorr: comma-separated schedulers")
    parser.add_argument("--horizon", type=int, default=1000, help="lorr: steps per episode")
    parser.add_argument("--team", type=int, default=None, help="lorr: the first K agents instead of teamSize")
    parser.add_argument("--robots", type=int, default=10_000, help="big: robots")
    parser.add_argument("--side", type=int, default=1600, help="big: the map's side")
    parser.add_argument("--steps", type=int, default=200, help="big: steps")
    parser.add_argument("--cache-gib", type=float, default=4.0, help="big: the field cache's limit, GiB")
    args = parser.parse_args()
    print(f"{cpu_model()}, {os.cpu_count()} cores, load {os.getloadavg()[0]:.2f}")
    if args.part == "dynamic":
        dynamic(args.worlds)
    elif args.part == "pibt":
        pibt_step_time()
    elif args.part == "fields":
        field_cache()
    elif args.part == "big":
        big(args.side, args.robots, args.steps, int(args.cache_gib * 2**30))
    else:
        lorr(args.problem or [*TEST_PROBLEMS, WAREHOUSE], args.schedulers.split(","), args.horizon, args.team)
    print(f"load after: {os.getloadavg()[0]:.2f}")


def _peak_mb() -> float:
    """The process's peak resident memory so far, in MB (Linux: ru_maxrss is in KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def lorr(problems: list[Path], schedulers: list[str], horizon: int, team: int | None) -> None:
    """One row per problem x scheduler (module docstring)."""
    from goalassign import StrategySpec, run_strategy
    from goalassign.lifelong import LifelongOptions, LifelongRun
    from goalassign.lorr import load_lorr

    print(f"{'problem':28s} {'robots':>6s} {'pool':>5s} {'scheduler':11s} {'exec':9s} {'H':>5s} {'tasks':>6s} "
          f"{'errands':>7s} {'thr/step':>8s} {'svc mean':>8s} {'svc max':>7s} {'idle':>7s} {'confl':>5s} "
          f"{'coll':>6s} {'ms mean':>7s} {'ms max':>8s} {'run s':>6s} {'peak MB':>7s}")
    for path in problems:
        t0 = time.perf_counter()
        sc = load_lorr(path, team)
        load_s = time.perf_counter() - t0
        runs = [(name, "pibt") for name in schedulers]
        if path.stem.startswith("maze"):
            runs += [(name, "reference") for name in schedulers]  # the paper's rules on the task pool too
        for name, execution in runs:
            run = LifelongRun(sc, LifelongOptions(horizon=horizon, scheduler=name,  # type: ignore[arg-type]
                                                  execution=execution))  # type: ignore[arg-type]
            for _ in range(horizon):
                run.step()
            st = run.stats()
            svc = "-" if st.service_mean is None else f"{st.service_mean:8.1f}"
            print(f"{path.stem:28s} {st.agents:6d} {st.task_pool:5d} {name:11s} {execution:9s} {st.horizon:5d} "
                  f"{st.tasks_finished:6d} {st.errands_finished:7d} {st.throughput:8.3f} {svc:>8s} "
                  f"{st.service_max or 0:7d} {st.idle_agent_steps:7d} {st.conflicts:5d} {st.collisions:6d} "
                  f"{st.step_ms_mean:7.2f} {st.step_ms_max:8.1f} {st.wall_s:6.1f} {_peak_mb():7.0f}")
            if st.messages:
                print(f"    {name}: {st.messages} messages in {st.message_rounds} rounds")
        print(f"    loaded in {load_s:.2f} s; {st.field_cache} (BFS {run.cache.bfs_s:.2f} s, last run); {st.notes}")
        if path.stem.startswith("maze"):
            for policy, execution in (("greedy", "reference"), ("optimal", "reference"), ("optimal", "pibt")):
                res = run_strategy(sc, StrategySpec(policy=policy, execution=execution, max_steps=1000))
                print(f"    one-shot goals ({sc.k}), {policy}, execution {execution}: makespan {res.makespan}, "
                      f"failed {res.failed}, static {res.static_makespan}, optimal {res.optimal_makespan}")


def big_problem(side: int, robots: int, seed: int = 0, endpoints: int = 256) -> Any:
    """A synthetic sortation warehouse (module docstring, ``--part big``): the scenario, with its task list.

    Shelves are 1 x 5 blocks in a lattice of period 3 rows x 8 columns (aisles of two rows between shelf
    rows, gaps of three columns between shelves), with a 4-cell cross aisle every 160 rows and columns and
    each shelf kept with probability 0.9 (seeded). ``endpoints`` free cells drawn at random are the stations,
    half emitters and half service points; a task is an emitter then one of the 8 service points nearest
    it (Manhattan), as a parcel goes from an emitter to a nearby chute. Robots start on distinct free cells
    that are not stations; the pool is 1.5 x the team, and the list holds pool + team tasks.
    """
    import numpy as np

    from goalassign.tasks import TaskSet, with_tasks
    from goalassign.world import Scenario

    rng = np.random.default_rng(seed)
    r, c = np.arange(side), np.arange(side)
    shelf_row = (r % 3 == 0) & (r >= 3) & (r < side - 3) & (r % 160 >= 4)
    shelf_col = ((c - 4) % 8 < 5) & (c >= 4) & (c < side - 8) & (c % 160 >= 4)
    keep = rng.random((side // 3 + 1, side // 8 + 1)) < 0.9
    blocked = shelf_row[:, None] & shelf_col[None, :] & keep[(r // 3)[:, None], ((c - 4) // 8)[None, :]]
    free = np.flatnonzero(~blocked.ravel())
    picked = rng.choice(free, size=endpoints + robots, replace=False)
    stations = np.stack(np.divmod(picked[:endpoints], side), axis=1)
    agents = np.stack(np.divmod(picked[endpoints:], side), axis=1)
    emit, serve = stations[: endpoints // 2], stations[endpoints // 2 :]
    near = np.argsort(np.abs(emit[:, None, :] - serve[None, :, :]).sum(axis=2), axis=1, kind="stable")[:, :8]
    pool = robots * 3 // 2
    count = pool + robots
    e = rng.integers(0, len(emit), size=count)
    s = near[e, rng.integers(0, 8, size=count)]
    tasks = TaskSet.from_tasks(np.stack([emit[e], serve[s]], axis=1).tolist(), pool=pool)
    sc = Scenario(side, agents, np.zeros((0, 2), dtype=np.int64), blocked, name=f"sortation-{side}-{robots}")
    return with_tasks(sc, tasks), tasks, int(free.size)


def big(side: int, robots: int, steps: int, cache_bytes: int) -> None:
    """``--part big``: lorr-greedy with PIBT on :func:`big_problem`, conflicts counted every step."""
    import numpy as np

    from goalassign.lifelong import LifelongOptions, LifelongRun

    t0 = time.perf_counter()
    sc, tasks, n_free = big_problem(side, robots)
    build_s = time.perf_counter() - t0
    print(f"map {side}x{side}: {n_free:,} free cells, {robots:,} robots, {tasks.count:,} tasks of 2 errands "
          f"({len(np.unique(tasks.cells, axis=0))} distinct errand cells), pool {tasks.pool:,}; built in "
          f"{build_s:.1f} s, peak {_peak_mb():.0f} MB")
    t0 = time.perf_counter()
    run = LifelongRun(sc, LifelongOptions(horizon=steps, scheduler="lorr-greedy", field_limit_bytes=cache_bytes),
                      tasks)
    setup_s = time.perf_counter() - t0
    conflicts = []
    for _ in range(steps):
        before = run.conflicts
        run.step()
        conflicts.append(run.conflicts - before)
    st = run.stats()
    total = setup_s + st.wall_s
    print(f"set-up {setup_s:.1f} s; {steps} steps in {st.wall_s:.1f} s (first {run.step_s[0]:.1f} s, then "
          f"{1000 * float(np.mean(run.step_s[1:])):.1f} ms mean, {1000 * max(run.step_s[1:]):.0f} ms max); "
          f"run {total:.1f} s; peak {_peak_mb():.0f} MB")
    print(f"conflicts {st.conflicts} (checked on each of {len(conflicts)} steps, largest {max(conflicts)}); "
          f"tasks finished {st.tasks_finished}, errands {st.errands_finished}, idle agent-steps "
          f"{st.idle_agent_steps}")
    print(f"{st.field_cache}; BFS {run.cache.bfs_s:.2f} s; cache limit {run.cache.limit_bytes:,} bytes = {run.cache.capacity} fields of "
          f"{run.cache.field_bytes:,} bytes")


def _warehouse_targets() -> tuple[Any, Any, Any, Any]:
    """The warehouse scenario, a field cache, the robots' box cells and each one's first-errand cell."""
    import numpy as np

    from goalassign.fieldcache import FieldCache
    from goalassign.lorr import load_lorr
    from goalassign.tasks import task_set

    sc = load_lorr(WAREHOUSE)
    ts = task_set(sc)
    assert ts is not None
    cache = FieldCache(sc.obstacles, limit_bytes=1 << 30)
    goals = ts.cells[ts.offsets[: sc.k]]
    return sc, cache, cache.local(sc.agents), np.asarray(goals)


def pibt_step_time() -> None:
    """ms per PIBT step for 2,500 robots: the compiled kernel and pymapf's pibt_step."""
    import random

    import numpy as np
    import pymapf
    from pymapf.algorithms.pibt import pibt_step

    from goalassign.pibt import Pibt, elapsed_priorities, neighbour_table

    sc, cache, pos, goals = _warehouse_targets()
    rows = cache.rows(goals)
    pibt = Pibt(neighbour_table(cache.box))
    prio = elapsed_priorities(np.zeros(sc.k))
    pibt.step(pos, cache.slab, rows, prio)  # warm-up (compilation or the on-disk cache)
    ours, cur = [], pos
    for _ in range(50):
        t0 = time.perf_counter()
        cur = pibt.step(cur, cache.slab, rows, prio)
        ours.append(time.perf_counter() - t0)
    w = cache.shape[1]
    names = [str(i) for i in range(sc.k)]
    here = {nm: divmod(int(p), w) for nm, p in zip(names, pos.tolist(), strict=True)}
    target = {nm: divmod(int(c), w) for nm, c in zip(names, cache.local(goals).tolist(), strict=True)}

    def distance(name: str, cell: tuple[int, int]) -> float:
        v = int(cache.slab[rows[int(name)], cell[0] * w + cell[1]])
        return float(v) if v >= 0 else float("inf")

    grid, theirs, rng = pymapf.GridMap(cache.box.astype(int).tolist()), [], random.Random(0)
    for _ in range(3):
        t0 = time.perf_counter()
        here = pibt_step(grid, names, here, target, {nm: float(prio[i]) for i, nm in enumerate(names)}, distance,
                         rng=rng) or here
        theirs.append(time.perf_counter() - t0)
    a, b = 1000 * float(np.mean(ours)), 1000 * float(np.mean(theirs))
    print(f"PIBT step, {sc.k} robots, warehouse 140x500: goalassign.pibt {a:.2f} ms (max {1000 * max(ours):.2f}), "
          f"pymapf {b:.1f} ms (max {1000 * max(theirs):.1f}): {b / a:.0f}x")


def field_cache() -> None:
    """Seconds and bytes of the warehouse's first-errand fields, then of 1,000 later errands."""
    from goalassign.tasks import task_set

    sc, cache, _, goals = _warehouse_targets()
    ts = task_set(sc)
    assert ts is not None
    t0 = time.perf_counter()
    cache.rows(goals)
    first_s = time.perf_counter() - t0
    n_first = len(cache)
    later = ts.cells[ts.offsets[: 1000] + 1]
    t0 = time.perf_counter()
    cache.rows(later)
    later_s = time.perf_counter() - t0
    print(f"{n_first} first-errand fields in {first_s:.2f} s ({1000 * first_s / n_first:.2f} ms each); "
          f"{len(cache) - n_first} later-errand fields in {later_s:.2f} s; {cache.describe()}")


def dynamic(n: int) -> None:
    """The issue-10 rows (module docstring)."""
    import numpy as np

    import goalassign as ga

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
    print(f"{n} worlds, seed 0")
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


if __name__ == "__main__":
    main()
