"""Speed figures of issue 12, before and after, measured side by side in one run.

    .venv/bin/python benchmarks/bench_speed.py --before /tmp/before/src     # full run
    .venv/bin/python benchmarks/bench_speed.py --quick                      # after only, smaller

``--before SRC`` names the ``src`` folder of an older checkout (for example
``git archive aa9d787 src | tar -x -C /tmp/before``); every figure is then also
measured with that code (same interpreter, same virtualenv, ``PYTHONPATH=SRC``),
interleaved with the current code, so that both see the same machine load.
Each figure is the best of a few repeats in a fresh subprocess, after a warm-up
(numba's on-disk cache loaded, imports done), except the startup and
end-to-end command figures, which are whole processes by definition.

Figures (the ratio column compares within this run only; the machine is noisy):

* startup: ``python -c "import numpy"`` against ``goalassign --version`` /
  ``--help`` and ``goalassign solve`` on one paper world;
* BFS: 1000 goal fields on the ``scale-256`` world (256x256, 20% obstacles)
  against a *cell-visit floor*: the same number of passes over the padded grid,
  each reading every free cell's four neighbours and writing the cell once (a
  row-major sweep, no queue, same output copy, same threads); any BFS that
  looks at each free cell's neighbours once costs at least this;
* ``solve`` on that world, in process (load + fields + optimal) and as a
  command, against scipy's csgraph BFS from the 1000 goals plus one
  ``linear_sum_assignment`` (the baseline);
* the reference simulation, k=1000 on the same world: greedy and optimal
  ranked every step, kernel against the Python step loop
  (``GOALASSIGN_SIMKERNEL=0``), and ``goalassign simulate`` end to end;
* ``goalassign simulate`` and ``goalassign solve`` phase by phase in one fresh
  process (imports, reading the file, numba's start, BFS, the Optimal value,
  the episode, the JSON line), the way the commands run them;
* ``goalassign bench --worlds 10000`` (optimal, min-sum, random, greedy);
* k=10,000 greedy (reference, every step) on 200x200 with 20% obstacles, and
  k=10,000 ``solve`` (optimal, the BFS-depth threshold search) on 512x512 with
  20% obstacles: time and peak memory (``ru_maxrss``).

Prints a table and writes ``speed.json`` beside this file.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent


# --- measurements, each run in a fresh subprocess: `bench_speed.py --measure NAME --dir DIR` ------------


def _scale_world(k: int = 1000, size: int = 256) -> Any:
    from goalassign.generate import GeneratorSpec, generate_one

    sc, _ = generate_one(GeneratorSpec(size=size, agents=(k, k), obstacles=None, density=0.2), 0, 0)
    return sc


def _big_world(k: int, size: int, density: float = 0.2, seed: int = 0) -> Any:
    """k agents and k goals on the largest connected component (the generator's rejection is too slow)."""
    import numpy as np
    from scipy import ndimage

    from goalassign.world import Scenario

    rng = np.random.Generator(np.random.PCG64(seed))
    flat = np.zeros(size * size, dtype=bool)
    flat[rng.choice(size * size, int(round(density * size * size)), replace=False)] = True
    obstacles = flat.reshape(size, size)
    labels, _ = ndimage.label(~obstacles, structure=[[0, 1, 0], [1, 1, 1], [0, 1, 0]])
    biggest = np.bincount(labels.ravel())[1:].argmax() + 1
    cells = rng.choice(np.flatnonzero(labels.ravel() == biggest), 2 * k, replace=False)
    rc = np.stack(np.divmod(cells, size), axis=1)
    return Scenario.from_cells(size, rc[:k].tolist(), rc[k:].tolist(), np.argwhere(obstacles).tolist())


def _arrays(sc: Any) -> tuple[Any, Any, Any]:
    return sc.obstacles, sc.goals, sc.agents


def _best(fn: Any, repeats: int) -> float:
    fn()
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def _floor_seconds(sc: Any) -> float:
    """The cell-visit floor for ``sc``'s goal fields (see the module docstring)."""
    from concurrent.futures import ThreadPoolExecutor

    import numba
    import numpy as np

    @numba.njit(nogil=True)
    def sweep(template: np.ndarray, n_cols: int, count: int, out: np.ndarray) -> None:  # pragma: no cover
        width = n_cols + 2
        dist = np.empty(template.shape[0], dtype=np.int32)
        n_rows = out.shape[1]
        for s in range(count):
            dist[:] = template
            for p in range(width, template.shape[0] - width):
                if dist[p] != -1:
                    a = min(dist[p + width], dist[p - width])
                    b = min(dist[p - 1], dist[p + 1])
                    dist[p] = min(a, b) + 1
            field = out[s]
            for r in range(n_rows):
                base = (r + 1) * width + 1
                for c in range(n_cols):
                    v = dist[base + c]
                    field[r, c] = v if v >= 0 else -1

    n = sc.size
    template = np.full((n + 2, n + 2), -1, dtype=np.int32)
    template[1:-1, 1:-1][~sc.obstacles] = 5
    template = template.ravel()
    m = sc.goals.shape[0]
    out = np.empty((m, n, n), dtype=np.int16)
    threads = os.cpu_count() or 1
    bounds = np.linspace(0, m, threads + 1).astype(int)

    def run() -> None:
        with ThreadPoolExecutor(threads) as pool:
            list(pool.map(lambda ab: sweep(template, n, ab[1] - ab[0], out[ab[0]:ab[1]]),
                          zip(bounds[:-1], bounds[1:], strict=True)))

    return _best(run, 3)


def measure(name: str, folder: Path) -> dict[str, Any]:
    """One figure, in this process (run by the parent with the code version under test)."""
    import resource

    out: dict[str, Any] = {}
    if name == "bfs":
        from goalassign.distance import Distances

        sc = _scale_world()
        out["seconds"] = _best(lambda: Distances(sc), 3)
        import goalassign.distance as gd

        if hasattr(gd, "cell_major_fields"):  # what `simulate --strategy greedy` computes now
            out["cell_major_seconds"] = _best(lambda: Distances(sc, layout="cell"), 3)
        if hasattr(gd, "field_dtype"):  # the current code: measure the floor beside it
            out["floor_seconds"] = _floor_seconds(sc)
            out["free_cells"] = int((~sc.obstacles).sum())
    elif name == "baseline":
        import numpy as np
        from scipy.optimize import linear_sum_assignment
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import shortest_path

        sc = _scale_world()
        n = sc.size

        def baseline() -> None:
            t0 = time.perf_counter()
            free = ~sc.obstacles
            idx = np.arange(n * n).reshape(n, n)
            a = np.concatenate([idx[:-1, :][free[:-1, :] & free[1:, :]], idx[:, :-1][free[:, :-1] & free[:, 1:]]])
            b = np.concatenate([idx[1:, :][free[:-1, :] & free[1:, :]], idx[:, 1:][free[:, :-1] & free[:, 1:]]])
            graph = coo_matrix((np.ones(a.size), (a, b)), shape=(n * n, n * n)).tocsr()
            goals = sc.goals[:, 0] * n + sc.goals[:, 1]
            d = shortest_path(graph, directed=False, unweighted=True, indices=goals)
            agents = sc.agents[:, 0] * n + sc.agents[:, 1]
            m = d[:, agents].T
            out["csgraph_seconds"] = time.perf_counter() - t0
            linear_sum_assignment(np.where(np.isinf(m), 1e9, m))

        t = time.perf_counter()
        baseline()
        out["seconds"] = time.perf_counter() - t
    elif name == "solve":
        import goalassign.distance as gd
        from goalassign.solvers import optimal
        from goalassign.world import load_scenario

        path = folder / "scale-256.json"
        if hasattr(gd, "goal_rows"):  # what `goalassign solve` does now: BFS rows, no fields
            out["seconds"] = _best(lambda: optimal(gd.goal_rows(*_arrays(load_scenario(path)))), 2)
            sc = load_scenario(path)
            out["load_seconds"] = _best(lambda: load_scenario(path), 2)
            out["rows_seconds"] = _best(lambda: gd.goal_rows(*_arrays(sc)), 2)
        else:
            out["seconds"] = _best(lambda: optimal(gd.Distances(load_scenario(path)).matrix), 2)
    elif name in ("simulate-phases", "solve-phases"):
        return _phases(name, folder)
    elif name in ("greedy", "optimal-every-step"):
        from goalassign import StrategySpec, run_strategy
        from goalassign.distance import Distances

        sc = _scale_world()
        policy = "greedy" if name == "greedy" else "optimal"
        spec = StrategySpec(policy=policy, ranking="every-step", execution="reference")
        best = float("inf")
        for _ in range(2):  # a fresh Distances each time: per-world caches are part of the figure
            dist = Distances(sc)
            dist.optimal_makespan  # noqa: B018 - the world's Optimal value, computed before the episode
            t = time.perf_counter()
            res = run_strategy(sc, spec, distances=dist)
            best = min(best, time.perf_counter() - t)
        out["seconds"] = best
        out.update(makespan=res.makespan, collisions=res.collisions, failed=res.failed)
    elif name == "k10000-solve":
        from goalassign.cli.core import optimal_by_threshold

        sc = _big_world(10_000, 512)
        t = time.perf_counter()
        a = optimal_by_threshold(sc)
        out["seconds"] = time.perf_counter() - t
        out.update(makespan=a.makespan, sum_of_costs=a.sum_of_costs, feasible=a.feasible)
    elif name == "k10000":
        import goalassign.distance as gd
        from goalassign import StrategySpec, run_strategy
        from goalassign.distance import Distances

        sc = _big_world(10_000, 200)
        t = time.perf_counter()
        cell = hasattr(gd, "cell_major_fields")  # the layout `goalassign simulate` uses now
        dist = Distances(sc, layout="cell") if cell else Distances(sc)
        out["distances_seconds"] = time.perf_counter() - t
        t = time.perf_counter()
        res = run_strategy(sc, StrategySpec(policy="greedy", execution="reference"), distances=dist)
        out["seconds"] = time.perf_counter() - t
        out.update(makespan=res.makespan, collisions=res.collisions, failed=res.failed, cell_major=cell,
                   field_bytes=int((dist.cellmajor if dist.cellmajor is not None else dist.fields).nbytes))
    else:
        raise SystemExit(f"unknown measurement {name}")
    out["peak_rss_mib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return out


def _phases(name: str, folder: Path) -> dict[str, Any]:
    """Seconds of each phase of ``simulate scale-256-mask.yaml --strategy greedy --json`` (or ``solve``), run
    here as the command runs them, in a fresh process (so the imports and numba's first load count)."""
    t0 = time.perf_counter()
    out: dict[str, Any] = {}

    def mark(phase: str) -> None:
        nonlocal t0
        t = time.perf_counter()
        out[phase] = round(t - t0, 4)
        t0 = t

    import goalassign.cli  # noqa: F401
    from goalassign.cli.options import load_inputs

    path = folder / "scale-256-mask.yaml"
    if name == "solve-phases":
        mark("import the CLI")
        [(_, sc)] = list(load_inputs((str(path),)))
        mark("read the file (numpy, yaml imported)")
        import numba  # noqa: F401

        mark("import numba")
        from goalassign.distance import bottleneck_lower_bound, goal_rows
        from goalassign.solvers import optimal

        arrays = (sc.obstacles, sc.goals, sc.agents)
        lb = bottleneck_lower_bound(*arrays)
        mark("lower bound: two multi-source BFS (numba's first kernel load)")
        assert lb is not None
        limit = lb + lb // 4 + 1
        m = goal_rows(*arrays, limit=limit)
        mark(f"agent-goal rows, BFS to depth {limit}")
        a = optimal(m)
        mark("optimal (matchings, LSA)")
        assert a.feasible
        json.dumps(a.as_dict())
        mark("JSON line")
    else:
        from goalassign import StrategySpec, run_strategy

        mark("import the CLI and the library")
        [(_, sc)] = list(load_inputs((str(path),)))
        mark("read the file")
        import numba  # noqa: F401

        mark("import numba")
        from goalassign.distance import Distances, field_dtype

        field_dtype(sc.obstacles)
        mark("field dtype: one BFS per component (numba's first kernel load)")
        dist = Distances(sc, layout="cell")
        mark("1000 BFS fields, cell-major")
        dist.optimal_makespan  # noqa: B018 - printed by the command
        mark("the world's Optimal value")
        res = run_strategy(sc, StrategySpec(policy="greedy", ranking="every-step", execution="reference"),
                           distances=dist)
        mark("the episode (kernel loads, 100 steps, paths)")
        json.dumps(res.to_json(paths=False, steps=False))
        mark("JSON line")
        out["makespan"] = res.makespan
    out["total"] = round(sum(v for k, v in out.items() if k != "makespan"), 4)
    return out


# --- the parent -----------------------------------------------------------------------------------


def _env(src: Path | None, kernel: bool = True) -> dict[str, str]:
    env = dict(os.environ)
    if src is not None:
        env["PYTHONPATH"] = str(src)
    if not kernel:
        env["GOALASSIGN_SIMKERNEL"] = "0"
    return env


def _sub(name: str, folder: Path, src: Path | None, kernel: bool = True) -> dict[str, Any]:
    cmd = [sys.executable, __file__, "--measure", name, "--dir", str(folder)]
    res = subprocess.run(cmd, capture_output=True, text=True, env=_env(src, kernel), check=True)
    out: dict[str, Any] = json.loads(res.stdout.strip().splitlines()[-1])
    return out


def _wall(cmd: list[str], src: Path | None, repeats: int, kernel: bool = True, warm: bool = True) -> float:
    """Best wall time of a whole process (``src``: run the CLI from that code)."""
    if cmd[0] == "goalassign":
        cmd = [sys.executable, "-c", "from goalassign.cli import main; main()", *cmd[1:]]
    best = float("inf")
    if warm:
        subprocess.run(cmd, capture_output=True, env=_env(src, kernel), check=True)  # warm file caches
    for _ in range(repeats):
        t = time.perf_counter()
        subprocess.run(cmd, capture_output=True, env=_env(src, kernel), check=True)
        best = min(best, time.perf_counter() - t)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--before", type=Path, default=None, help="src folder of the code to compare with")
    ap.add_argument("--quick", action="store_true", help="1,000-world bench, no k=10,000, fewer repeats")
    ap.add_argument("--no-bench", action="store_true", help="skip the `goalassign bench` row")
    ap.add_argument("--phases-only", action="store_true",
                    help="only the phase rows, the baseline and the obstacle_mask commands; writes speed_phases.json")
    ap.add_argument("--measure", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--dir", type=Path, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.measure:
        print(json.dumps(measure(args.measure, args.dir)))
        return

    reps = 3 if args.quick else 7
    versions: list[tuple[str, Path | None]] = [("after", None)]
    if args.before:
        versions.insert(0, ("before", args.before.resolve()))
    load = [os.getloadavg()[0]]
    rows: list[dict[str, Any]] = []

    def add(figure: str, **values: Any) -> None:
        rows.append({"figure": figure, **values})
        print(f"  {figure}: {values}", file=sys.stderr, flush=True)

    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        from goalassign.generate import generate
        from goalassign.world import save_scenario

        small = save_scenario(generate("paper", 1, seed=0).scenarios[0], folder / "paper.yaml")
        big_sc = _scale_world()
        # Cell lists (every version reads them) and, for the current code, the compact obstacle_mask.
        compact = {"compact": False} if "compact" in save_scenario.__code__.co_varnames else {}
        big_yaml = save_scenario(big_sc, folder / "scale-256.yaml", **compact)
        save_scenario(big_sc, folder / "scale-256.json", **compact)
        masked = bool(compact)
        if masked:
            save_scenario(big_sc, folder / "scale-256-mask.yaml", compact=True)
            save_scenario(big_sc, folder / "scale-256-mask.json", compact=True)

        numpy_s = _wall([sys.executable, "-c", "import numpy"], None, reps)
        add("python -c 'import numpy'", after=numpy_s)
        if args.phases_only:
            for _ in range(2):  # interleaved, twice: the machine's load moves
                for name in ("simulate-phases", "solve-phases"):
                    runs = [_sub(name, folder, None) for _ in range(reps)]
                    add(f"{name} (scale-256-mask.yaml, fresh process; best total of {reps})",
                        after=min(runs, key=lambda r: r["total"]))
                add("baseline: scipy csgraph BFS + one linear_sum_assignment", after=_sub("baseline", folder, None))
                for label, cmd in [("goalassign solve scale-256-mask.yaml (obstacle_mask)",
                                    ["goalassign", "solve", str(folder / "scale-256-mask.yaml")]),
                                   ("goalassign simulate scale-256-mask.yaml --strategy greedy (obstacle_mask)",
                                    ["goalassign", "simulate", str(folder / "scale-256-mask.yaml"), "--strategy",
                                     "greedy"])]:
                    add(label, after=_wall(cmd, None, 3))
        if not args.phases_only:
            for label, cmd in [("goalassign --version", ["goalassign", "--version"]),
                               ("goalassign --help", ["goalassign", "--help"]),
                               ("goalassign solve (one paper world)", ["goalassign", "solve", str(small)])]:
                vals = {v: _wall(cmd, src, reps) for v, src in versions}
                add(label, **vals, ratio_to_numpy_import={v: round(t / numpy_s, 2) for v, t in vals.items()})

            if masked:
                for name in ("simulate-phases", "solve-phases"):
                    runs = [_sub(name, folder, None) for _ in range(reps)]
                    add(f"{name} (scale-256-mask.yaml, fresh process; best total of {reps})",
                        after=min(runs, key=lambda r: r["total"]))
            for name in ("bfs", "solve", "greedy", "optimal-every-step"):
                figs: dict[str, Any] = {v: _sub(name, folder, src) for v, src in versions}
                if name in ("greedy", "optimal-every-step"):
                    figs["python step loop (GOALASSIGN_SIMKERNEL=0)"] = _sub(name, folder, None, kernel=False)
                add(name, **figs)
            add("baseline: scipy csgraph BFS + one linear_sum_assignment", after=_sub("baseline", folder, None))
            for label, cmd in [("goalassign solve scale-256.yaml", ["goalassign", "solve", str(big_yaml)]),
                               ("goalassign solve scale-256.json", ["goalassign", "solve", str(folder / "scale-256.json")]),
                               ("goalassign simulate scale-256.yaml --strategy greedy",
                                ["goalassign", "simulate", str(big_yaml), "--strategy", "greedy"])]:
                add(label, **{v: _wall(cmd, src, 1 if args.quick else 2) for v, src in versions})
            if masked:
                for label, cmd in [("goalassign solve scale-256-mask.yaml (obstacle_mask)",
                                    ["goalassign", "solve", str(folder / "scale-256-mask.yaml")]),
                                   ("goalassign simulate scale-256-mask.yaml --strategy greedy (obstacle_mask)",
                                    ["goalassign", "simulate", str(folder / "scale-256-mask.yaml"), "--strategy", "greedy"])]:
                    add(label, after=_wall(cmd, None, 1 if args.quick else 2))

            worlds = 1000 if args.quick else 10000
            if args.no_bench:
                worlds = 0
            bench = ["goalassign", "bench", "--worlds", str(worlds), "--strategies", "optimal,min-sum,random,greedy"]
            if worlds:
                add(f"goalassign bench --worlds {worlds}", **{v: _wall(bench, src, 1, warm=False) for v, src in versions})
            if not args.quick:
                add("k=10,000 greedy, 200x200", after=_sub("k10000", folder, None))
                add("k=10,000 solve (optimal), 512x512", after=_sub("k10000-solve", folder, None))
    load.append(os.getloadavg()[0])

    # benchmarks/ is on sys.path when a script here runs; imported here, not in the measuring subprocesses
    from bench_scale import cpu_model

    machine = {
        "cores": os.cpu_count(), "cpu": cpu_model(), "python": platform.python_version(),
        "load_1min_start_end": load, "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
    }
    out = HERE / ("speed_phases.json" if args.phases_only else "speed.json")
    out.write_text(json.dumps({"machine": machine, "rows": rows}, indent=1) + "\n")
    print(json.dumps(machine))
    for r in rows:
        print(json.dumps(r))


if __name__ == "__main__":
    main()
