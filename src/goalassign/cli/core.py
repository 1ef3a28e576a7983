"""Core commands: generate, solve, simulate, bench.

The library is imported inside the commands (numpy, pydantic, scipy and numba
only when a command needs them), so ``goalassign --help`` starts at once.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

import click

from ..errors import InputError
from ..worldlimits import MAX_SIZE
from .options import (
    MAX_WORLDS,
    SEED,
    WORKERS,
    LazyChoice,
    build_runtime,
    build_spec,
    cap_workers,
    first_error,
    float_range,
    int_range,
    llm_options,
    load_inputs,
    map_options,
    parse_policies,
    policy_names,
    run_options,
    runtime_options,
    stack_options,
)

if TYPE_CHECKING:
    from ..generate import GeneratorSpec
    from ..solvers import Assignment
    from ..spec import StrategySpec
    from ..world import Scenario


def _preset_names() -> list[str]:
    from ..generate import PRESETS

    return sorted(PRESETS)


def generate_one(spec: GeneratorSpec, seed: int, index: int) -> tuple[Scenario, int]:
    """:func:`goalassign.generate.generate_one` (imported on first use)."""
    from ..generate import generate_one as draw

    return draw(spec, seed, index)


def _generator(preset: str, size: int | None, agents: str | None, obstacles: str | None,
               density: float | None, keep_unreachable: bool) -> GeneratorSpec:
    from pydantic import ValidationError

    from ..generate import GeneratorSpec, get_preset

    base = get_preset(preset)
    if obstacles is not None and density is not None:
        raise InputError("--obstacles and --density both set the obstacles; give one of them")
    upd: dict[str, Any] = {}
    if size is not None:
        upd["size"] = size
    if agents is not None:
        upd["agents"] = _range(agents, "--agents")
    if obstacles is not None:
        upd["obstacles"] = _range(obstacles, "--obstacles")
        upd["density"] = None
    if density is not None:
        upd["density"] = density
        upd["obstacles"] = None
    if keep_unreachable:
        upd["require_reachable"] = False
    try:
        return GeneratorSpec.model_validate({**base.model_dump(), **upd})
    except ValidationError as exc:
        raise InputError(first_error(exc)) from None


def optimal_by_threshold(sc: Scenario) -> Assignment:
    """``optimal`` of the scenario's agent-goal matrix, with BFS only as deep as the answer needs.

    The bottleneck value ``b`` and the min-sum tie-break among assignments of
    largest distance ``b`` use only distances <= ``b``, so a matrix in which every
    distance above some limit ``L >= b`` is marked unreachable gives the same
    assignment. Starting from a lower bound (two multi-source BFS), ``L`` grows
    until that matrix has a complete assignment; each BFS stops at depth ``L``.
    At k=10,000 on 512x512 the bottleneck is about 18 while full BFS rows reach
    every cell: most of the work of the full matrix is never needed.
    """
    from ..distance import bottleneck_lower_bound, goal_rows
    from ..solvers import optimal

    arrays = (sc.obstacles, sc.goals, sc.agents)
    lb = bottleneck_lower_bound(*arrays)
    longest = int((~sc.obstacles).sum()) - 1  # no BFS distance exceeds this
    if lb is None:
        return optimal(goal_rows(*arrays))  # some agent or goal is walled off: the full matrix says so
    limit = lb + lb // 4 + 1
    while True:
        a = optimal(goal_rows(*arrays, limit=limit))
        if a.feasible or limit >= longest:
            return a
        limit = min(longest, 2 * limit)


def _writable(folder: str, what: str = "--out") -> Path:
    """``folder`` checked as an output folder (:func:`goalassign.fileio.check_output`), or a one-line input
    error; nothing is created (the writer makes the folder once there is something to write)."""
    from ..fileio import check_output

    return check_output(folder, folder=True, what=what)


def _range(text: str, opt: str) -> tuple[int, int]:
    try:
        parts = [int(p) for p in text.replace("..", ",").split(",")]
    except ValueError:
        raise click.BadParameter(f"expected N or LO..HI, got {text!r}", param_hint=opt) from None
    if len(parts) == 1:
        return parts[0], parts[0]
    if len(parts) == 2:
        return parts[0], parts[1]
    raise click.BadParameter(f"expected N or LO..HI, got {text!r}", param_hint=opt)


generator_options = stack_options(
    click.option("--preset", type=LazyChoice(_preset_names), default="paper", show_default=True,
                 help="World distribution (paper: N=20, k in 2..6, 15..30 obstacles)."),
    click.option("--size", type=int_range(2, MAX_SIZE), default=None, help="Override the grid side N."),
    click.option("--agents", "agents_range", default=None, help="Override k: N or LO..HI (inclusive)."),
    click.option("--obstacles", default=None, help="Override the obstacle count: N or LO..HI."),
    click.option("--density", type=float_range(0, 1, max_open=True), default=None,
                 help="Obstacle fraction instead of a count."),
    click.option("--keep-unreachable", is_flag=True,
                 help="Keep worlds in which some agent cannot reach some goal (rejected by default)."),
)


@click.command()
@generator_options
@click.option("--count", type=int_range(1, MAX_WORLDS), default=100, show_default=True, help="Number of worlds.")
@click.option("--seed", type=SEED, default=0, show_default=True, help="World i comes from (seed, i) on every machine.")
@click.option("--out", type=click.Path(file_okay=False), required=True, help="Folder for one scenario file per world.")
@click.option("--format", "fmt", type=click.Choice(["yaml", "json"]), default="yaml", show_default=True)
def generate(preset: str, size: int | None, agents_range: str | None, obstacles: str | None,
             density: float | None, keep_unreachable: bool, count: int, seed: int, out: str, fmt: str) -> None:
    """Write COUNT seeded random scenarios to OUT (one file per world).

    Worlds in which some agent cannot reach some goal are redrawn unless
    --keep-unreachable is given; the number redrawn is reported.
    """
    from ..fileio import mkdirs
    from ..generate import GenerationError
    from ..world import save_scenario

    spec = _generator(preset, size, agents_range, obstacles, density, keep_unreachable)
    folder = _writable(out)
    rejected = 0
    from tqdm import tqdm

    worlds = []
    with tqdm(total=count, desc="generate", unit="world", disable=count < 200 or not sys.stderr.isatty()) as bar:
        for i in range(count):
            try:
                sc, rej = generate_one(spec, seed, i)
            except GenerationError as exc:
                raise InputError(str(exc)) from None
            rejected += rej
            worlds.append(sc)
            bar.update()
    new: list[Path] = []
    try:
        mkdirs(folder)
        for sc in worlds:  # every world is drawn before any file is written: nothing half-written
            path = folder / f"{sc.name}.{fmt}"
            fresh = not path.exists()
            save_scenario(sc, path)
            if fresh:
                new.append(path)
    except InputError as exc:  # a full disk: remove the files this command added, not a partial set
        for path in new:
            path.unlink(missing_ok=True)
        raise InputError(f"{exc}; the {len(new)} new files written before were removed" if new else str(exc)) from None
    click.echo(f"wrote {count} worlds to {folder} (seed {seed}, preset {preset}); "
               f"{rejected} draws rejected as unreachable", err=True)


@click.command()
@click.argument("files", nargs=-1, type=click.Path(dir_okay=False))
@map_options
@click.option("--solver", type=click.Choice(["optimal", "min-sum", "brute-force"]), default="optimal", show_default=True,
              help="optimal: min-max (bottleneck) then min-sum; min-sum: Hungarian; brute-force: all permutations (k <= 8).")
@click.option("--json", "as_json", is_flag=True, help="One JSON object per file per line.")
def solve(files: tuple[str, ...], map_file: str | None, scen_file: str | None, n_agents: int | None,
          solver: str, as_json: bool) -> None:
    """Centralized assignment of each scenario FILE.

    Prints the assignment (agent number -> goal letter), its makespan (the
    largest BFS distance, i.e. the bottleneck value) and its sum of costs.
    """
    from ..distance import goal_rows
    from ..solvers import BRUTE_FORCE_MAX_K
    from ..solvers import solve as solve_matrix

    inputs = load_inputs(files, map_file, scen_file, n_agents)
    for name, sc in inputs:  # every input is checked before the first result is printed
        if solver == "brute-force" and sc.k > BRUTE_FORCE_MAX_K:
            raise InputError(f"brute-force is limited to {BRUTE_FORCE_MAX_K} agents, the scenario has {sc.k}", name)
    for name, sc in inputs:
        if solver == "optimal":
            a = optimal_by_threshold(sc)
        else:  # only the agent-goal matrix is needed: BFS rows, no N x N field per goal
            a = solve_matrix(goal_rows(sc.obstacles, sc.goals, sc.agents), solver)
        rec: dict[str, Any] = {"file": name, "solver": solver, "agents": sc.k, "assignment": a.as_dict(),
               "makespan": a.makespan, "sum_of_costs": a.sum_of_costs, "feasible": a.feasible}
        if as_json:
            click.echo(json.dumps(rec))
        elif a.feasible:
            pairs = " ".join(f"{k}->{v}" for k, v in rec["assignment"].items())
            click.echo(f"{name}: makespan {a.makespan}, sum {a.sum_of_costs}: {pairs}")
        else:
            click.echo(f"{name}: infeasible (no complete assignment over reachable pairs)")


def check_inputs(inputs: list[tuple[str, Scenario]], spec: StrategySpec) -> None:
    """Refuse, naming the file, an input the strategy cannot run, before any of them runs: a world with
    events under an execution model that keeps the world fixed."""
    from ..execution.models import REGISTRY

    if spec.horizon is not None:
        check_task_pools(inputs)
        return
    execution = spec.resolved_execution()
    if REGISTRY[execution].changing_worlds:
        return
    for name, sc in inputs:
        if sc.events:
            raise InputError(f"the world changes during the episode (events): it runs under execution 'reference' "
                             f"only, not {execution!r}", name)


def check_task_pools(inputs: list[tuple[str, Scenario]]) -> None:
    """Refuse, naming the file, an input without a task list (``meta.lifelong``) for a ``--horizon`` strategy."""
    from ..tasks import task_set

    for name, sc in inputs:
        if task_set(sc, name) is None:
            raise InputError("the world has no task list (meta.lifelong): --horizon runs task-pool problems only "
                             "(a LoRR problem .json, or a scenario converted from one)", name)


def pool_notes(inputs: list[tuple[str, Scenario]]) -> None:
    """Each task-pool input's line of the LoRR rules it does not model, on stderr (as ``goalassign lifelong``)."""
    for name, sc in inputs:
        notes = (sc.meta.get("lifelong") or {}).get("notes")
        if notes:
            click.echo(f"{name}: {notes}", err=True)


def pool_line(name: str, res: Any) -> str:
    """One task-pool episode as the text line of simulate and bench."""
    p = res.stats.pool
    svc = "-" if p.service_mean is None else f"{p.service_mean:.1f} (max {p.service_max})"
    return (f"{name}: {res.strategy} ({res.execution}, {res.agents} agents, pool {p.size}, {p.horizon} steps) "
            f"tasks {p.tasks_finished} ({p.errands_finished} errands), throughput {p.throughput:.3f}/step, "
            f"service {svc}, idle {p.idle_agent_steps} agent-steps, reassignments {p.reassignments}, "
            f"conflicts {p.conflicts}, collisions {res.collisions}, step {p.step_ms_mean:.1f} ms mean "
            f"({p.step_ms_max:.0f} max, wall-clock)")


@click.command()
@click.argument("files", nargs=-1, type=click.Path(dir_okay=False))
@map_options
@click.option("--strategy", type=LazyChoice(policy_names),
              required=True, help="Ranking policy of every agent.")
@run_options
@llm_options
@runtime_options
@click.option("--seed", type=SEED, default=0, show_default=True, help="Seed of stochastic policies (random).")
@click.option("--paths", is_flag=True, help="With --json: add each agent's path, one cell per timestep.")
@click.option("--steps", "record_steps", is_flag=True, help="With --json: add each step's rankings and targets.")
@click.option("--json", "as_json", is_flag=True, help="One JSON object per file per line.")
def simulate(files: tuple[str, ...], map_file: str | None, scen_file: str | None, n_agents: int | None,
             strategy: str, seed: int, paths: bool, record_steps: bool, as_json: bool, **opts: Any) -> None:
    """Run one strategy on each scenario FILE and report its makespan.

    The JSON line has file, strategy, makespan, failed, collisions,
    finished_on (agent -> goal letter), arrivals (agent -> step), the t=0
    assignment, its static makespan, the optimal makespan and the count of
    each ranking status (status_ok / _repaired / _fallback / _truncated; every
    ranking of a classical policy is ok, so its status_ok counts the agents'
    rankings).
    LLM strategies add calls, cache_hits, retries, prompt_tokens,
    completion_tokens and cost_usd.
    """
    from ..execution import run_strategy

    runtime = build_runtime(opts)
    spec = build_spec(strategy, **opts)
    if runtime.dry_run:
        if spec.policy != "llm":
            raise click.UsageError("--dry-run applies to --strategy llm")
        if runtime.records_dir is None:
            from dataclasses import replace

            from ..fileio import check_output

            runtime = replace(runtime, records_dir=check_output("goalassign-dry-run", folder=True, what="--records"))
    if spec.horizon is not None and (paths or record_steps):
        raise click.UsageError("--paths and --steps do not apply with --horizon (a task pool records its stats)")
    paths = paths or spec.resolved_execution() == "mapf"
    from ..distance import Distances
    from ..execution.kernel import prefers_cell_major

    cell_major = prefers_cell_major(spec, record_steps)
    inputs = load_inputs(files, map_file, scen_file, n_agents)
    check_inputs(inputs, spec)  # every input before the first result: no output, then another file's error
    if spec.horizon is not None:
        pool_notes(inputs)
    for name, sc in inputs:
        try:
            # Greedy ranked every step reads every cell's distances: compute them cell-major (same numbers).
            dist = (Distances(sc, layout="cell") if cell_major and not sc.events and spec.horizon is None
                    else None)
            res = run_strategy(sc, spec, seed=seed, record_steps=record_steps, runtime=runtime, distances=dist)
        except InputError as exc:  # say which input it was
            raise exc if exc.source is not None else InputError(exc.problem, name) from None
        if runtime.dry_run:
            from .llm import print_dry_run

            print_dry_run(name, res, runtime.records_dir, as_json)
            continue
        rec = {"file": name, **res.to_json(paths=paths, steps=record_steps)}
        rec["strategy"] = spec.display_name
        if as_json:
            click.echo(json.dumps(rec))
        elif res.stats.pool is not None:
            click.echo(pool_line(name, res))
        else:
            status = "FAILED" if res.failed else "ok"
            line = (f"{name}: {spec.display_name} ({res.execution}, rank {res.ranking}) makespan {res.makespan} "
                    f"[{status}], optimal {res.optimal_makespan}, collisions {res.collisions}")
            dyn = res.stats.dynamic
            if dyn is not None:  # a dynamic world (goalassign.execution.changes)
                mean = "-" if dyn.service_mean is None else f"{dyn.service_mean:.2f}"
                line = (f"{name}: {spec.display_name} ({res.execution}, rank {res.ranking}) makespan {res.makespan} "
                        f"[{status}], goals served {dyn.goals_served}/{dyn.goals_total}, service mean {mean} "
                        f"max {dyn.service_max}, throughput {dyn.throughput_100:.1f}/100 steps, "
                        f"events {dyn.events}, collisions {res.collisions}")
            click.echo(line)


@click.command()
@generator_options
@click.option("--worlds", type=int_range(1, MAX_WORLDS), default=100, show_default=True,
              help="Number of generated worlds.")
@click.option("--seed", type=SEED, default=0, show_default=True, help="World and policy seed.")
@click.option("--dir", "scen_dir", type=click.Path(file_okay=False, exists=True), default=None,
              help="Use the scenario files of this folder instead of generating worlds.")
@click.option("--map", "map_file", type=click.Path(dir_okay=False), default=None,
              help="MovingAI .map file: bench on one world from --map/--scen with --agents K agents.")
@click.option("--scen", "scen_file", type=click.Path(dir_okay=False), default=None,
              help="MovingAI .scen file (its first K lines; K from --agents).")
@click.option("--strategies", default="optimal,min-sum,greedy,random", show_default=True,
              help="Comma-separated policies, all run on the same worlds.")
@run_options
@llm_options
@runtime_options
@click.option("--workers", type=WORKERS, default=None,
              help="Worker processes, at most one per world and per core. [default: all cores, at most 8]")
@click.option("--out", type=click.Path(file_okay=False), default=None, help="Write episodes.csv and summary.json here.")
@click.option("--json", "as_json", is_flag=True, help="Print the summary as one JSON object.")
def bench(preset: str, size: int | None, agents_range: str | None, obstacles: str | None, density: float | None,
          keep_unreachable: bool, worlds: int, seed: int, scen_dir: str | None, map_file: str | None,
          scen_file: str | None, strategies: str, workers: int | None, out: str | None, as_json: bool,
          **opts: Any) -> None:
    """Run every strategy on the same worlds and compare with the paper.

    Prints, per strategy, the mean static makespan (max BFS distance of the
    t=0 assignment) and the mean executed makespan (reference simulation
    unless --execution says otherwise), each with a 95% CI; the paired mean gap
    to Optimal on the same worlds; failures; the mean by number of agents; and
    the paper's number beside the column the paper used (marked *).
    """
    from tqdm import tqdm

    from ..bench import default_workers, format_table, run_bench, summarise, write_outputs
    from ..generate import GenerationError, get_preset

    runtime = build_runtime(opts)
    specs = [build_spec(p, **opts) for p in parse_policies(strategies)]
    if out is not None:
        _writable(out)  # fail before the run, not after it
    scenarios = None
    if scen_dir:
        files = sorted(p for p in Path(scen_dir).iterdir() if p.suffix.lower() in (".yaml", ".yml", ".json"))
        if not files:
            raise InputError("no .yaml/.yml/.json scenario files", scen_dir)
        scenarios = [sc for _, sc in load_inputs(tuple(map(str, files)))]
        n = len(scenarios)
    elif map_file or scen_file:
        lo, hi = _range(agents_range, "--agents") if agents_range else (0, 0)
        if not agents_range or lo != hi:
            raise InputError("--map and --scen need --agents K (one number)")
        scenarios = [sc for _, sc in load_inputs((), map_file, scen_file, lo)]
        scen_dir, agents_range, n = f"{map_file}+{Path(scen_file or '').name}", None, 1
    else:
        n = worlds
    gen = _generator(preset, size, agents_range, obstacles, density, keep_unreachable)
    pooled = specs[0].horizon is not None  # --horizon is every strategy's option
    if pooled:
        if scenarios is None:
            raise InputError("--horizon runs task-pool problems: give --dir with LoRR problem .json files (or "
                             "scenarios converted from them); generated worlds have no task list")
        check_task_pools([(sc.name, sc) for sc in scenarios])
    with tqdm(total=n, desc="bench", unit="world", disable=not sys.stderr.isatty()) as bar:
        try:
            rows = run_bench(specs, generator=gen, worlds=worlds, seed=seed, scenarios=scenarios,
                             workers=cap_workers(workers or default_workers(), n), progress=bar.update,
                             runtime=runtime)
        except GenerationError as exc:
            raise InputError(str(exc)) from None
    if pooled:
        _bench_pools(rows, scenarios or [], out, as_json, f"{n} worlds from {scen_dir}")
        return
    # The paper's numbers belong beside rows only on the paper's own world distribution.
    paper_worlds = scenarios is None and gen == get_preset("paper")
    summaries = summarise(rows, specs, paper_worlds=paper_worlds)
    if out:
        write_outputs(Path(out), rows, summaries)
    if as_json:
        click.echo(json.dumps({
            "worlds": n, "seed": seed, "preset": None if scen_dir else preset,
            "strategies": {s.name: s.as_dict() for s in summaries},
        }))
    else:
        src = f"{n} worlds from {scen_dir}" if scen_dir else f"{n} '{preset}' worlds, seed {seed}"
        click.echo(f"{src}\n{format_table(summaries)}")
        if out:
            click.echo(f"wrote {out}/episodes.csv and {out}/summary.json")


def _bench_pools(rows: list[dict[str, Any]], scenarios: list[Scenario], out: str | None, as_json: bool,
                 src: str) -> None:
    """bench --horizon: one line per strategy and world (a task pool's numbers are not a makespan), the
    rows in ``episodes.csv`` and ``summary.json`` under ``out``."""
    from ..fileio import write_atomic

    keys = ("agents", "pool_size", "pool_horizon", "pool_tasks_finished", "pool_throughput", "pool_service_mean",
            "pool_service_max", "pool_idle_agent_steps", "pool_reassignments", "pool_conflicts", "collisions",
            "pool_step_ms_mean", "pool_step_ms_max")
    summary = [{"world": r["world"], "strategy": r["strategy"], **{k: r.get(k) for k in keys}} for r in rows]
    if out:
        from ..bench import write_outputs

        write_outputs(Path(out), rows, [])
        write_atomic(Path(out) / "summary.json", json.dumps({"task_pools": summary}, indent=2) + "\n")
    if as_json:
        click.echo(json.dumps({"worlds": len(scenarios), "task_pools": summary}))
        return
    click.echo(src)
    for r in summary:
        svc = "-" if r["pool_service_mean"] is None else f"{r['pool_service_mean']:.1f}"
        click.echo(f"{r['world']}: {r['strategy']}: {r['agents']} agents, pool {r['pool_size']}, "
                   f"{r['pool_horizon']} steps: tasks {r['pool_tasks_finished']}, throughput "
                   f"{r['pool_throughput']:.3f}/step, service {svc} (max {r['pool_service_max']}), conflicts "
                   f"{r['pool_conflicts']}, step {r['pool_step_ms_mean']:.1f} ms mean (wall-clock)")
    pool_notes([(sc.name, sc) for sc in scenarios])
    if out:
        click.echo(f"wrote {out}/episodes.csv and {out}/summary.json")


COMMANDS = [generate, solve, simulate, bench]
