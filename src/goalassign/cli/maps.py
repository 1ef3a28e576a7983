"""Map commands: ``convert`` turns MovingAI benchmark files, or a LoRR problem, into a scenario file;
``lifelong`` runs a task-pool problem with PIBT."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import click

from .. import vocab
from ..errors import InputError
from ..worldlimits import MAX_AGENTS
from .options import SEED, int_range

if TYPE_CHECKING:
    from ..world import Scenario


@click.command()
@click.argument("map_file", metavar="MAP|PROBLEM", type=click.Path(dir_okay=False))
@click.argument("scen_file", metavar="[SCEN]", type=click.Path(dir_okay=False), required=False)
@click.option("--agents", "n_agents", type=int_range(1, MAX_AGENTS), default=None,
              help="K: the first K lines of SCEN become agents 1..K and goals A, B, ... (required with SCEN); "
                   "with a LoRR problem, the first K agents instead of teamSize.")
@click.option("--out", type=click.Path(dir_okay=False), required=True,
              help="Scenario file to write (.yaml, .yml or .json).")
def convert(map_file: str, scen_file: str | None, n_agents: int | None, out: str) -> None:
    """Convert a MovingAI MAP (.map) and SCEN (.scen) pair, or a LoRR PROBLEM (.json), into a scenario file.

    MovingAI's (x, y) counts y down from the top line; scenario cells are
    [row, col] with row 0 at the bottom, so row = height-1-y, col = x. A
    non-square map is padded with obstacles to a square of side max(height,
    width) (extra rows on top, extra columns on the right). Distances are
    recomputed by 4-connected BFS; the file's octile lengths are ignored.

    A LoRR problem (a JSON file with mapFile, agentFile and taskFile) gives its
    first teamSize agents, its tasks (each an ordered list of errand cells) and
    its task_pool (numTasksReveal x teamSize, rounded down) in the scenario's
    meta.lifelong, the map as an obstacle_mask, and one line of the rules it
    states that are not modelled (rotation ticks, footprints, delays).
    """
    from ..lorr import is_lorr_problem, load_lorr
    from ..world import save_scenario

    lorr = scen_file is None and is_lorr_problem(map_file)
    if lorr:
        sc = load_lorr(map_file, n_agents)
    else:
        if scen_file is None:
            raise InputError("expected MAP SCEN (MovingAI) or a LoRR problem .json with mapFile, agentFile and "
                             "taskFile", map_file)
        if n_agents is None:
            raise InputError("--agents K is required with MAP SCEN")
        from ..movingai import load_movingai

        sc = load_movingai(map_file, scen_file, n_agents)
    try:
        path = save_scenario(sc, Path(out), compact=True if lorr else None)
    except OSError as exc:
        raise InputError(f"cannot write here: {exc.strerror or exc}", out) from None
    tasks = f", {len(sc.meta['lifelong']['tasks'])} tasks, pool {sc.meta['lifelong']['task_pool']}" if lorr else ""
    click.echo(f"wrote {path}: {sc.size}x{sc.size}, {sc.k} agents{tasks}, {int(sc.obstacles.sum())} obstacles",
               err=True)
    if lorr and sc.meta["lifelong"].get("notes"):
        click.echo(sc.meta["lifelong"]["notes"], err=True)


def _lifelong_scenario(path: str, team: int | None) -> Scenario:
    """A LoRR problem (.json with mapFile, agentFile, taskFile) or a scenario file with a task list."""
    from ..lorr import is_lorr_problem, load_lorr
    from ..tasks import task_set
    from ..world import load_scenario

    if is_lorr_problem(path):
        return load_lorr(path, team)
    sc = load_scenario(path)
    if task_set(sc, path) is None:
        raise InputError("the scenario has no task list (meta.lifelong): give a LoRR problem or a converted one",
                         path)
    if team is not None:
        raise InputError("--agents applies to a LoRR problem file; a scenario has its own agents", path)
    return sc


@click.command()
@click.argument("problem", metavar="PROBLEM", type=click.Path(dir_okay=False))
@click.option("--horizon", type=click.IntRange(1, 1_000_000), default=vocab.DEFAULT_HORIZON, show_default=True,
              help="Steps of the episode (the score is the tasks finished within them).")
@click.option("--scheduler", type=click.Choice(vocab.LIFELONG_POLICIES),
              default=vocab.DEFAULT_LIFELONG_SCHEDULER, show_default=True, help="Who gets which open task (goalassign.lifelong).")
@click.option("--agents", "team", type=int_range(1, MAX_AGENTS), default=None,
              help="With a LoRR problem: the first K agents instead of teamSize.")
@click.option("--reassign", type=click.Choice(vocab.REASSIGNS), default=vocab.DEFAULT_REASSIGN, show_default=True,
              help="until-pickup: a task may change hands until its agent reaches its first errand.")
@click.option("--switch-penalty", type=int_range(0, 10**9), default=vocab.DEFAULT_SWITCH_PENALTY, show_default=True,
              help="With until-pickup: added to the cost of a pair that moves a task or an agent.")
@click.option("--execution", default=vocab.DEFAULT_LIFELONG_EXECUTION, show_default=True, metavar="pibt|reference",
              help="pibt: collision-free moves; reference: the paper's move-and-collide rules (collisions counted).")
@click.option("--seed", type=SEED, default=0, show_default=True, help="Seed of PIBT's tie-breaking.")
@click.option("--field-cache-mb", type=int_range(1, 1 << 20), default=vocab.DEFAULT_FIELD_CACHE_BYTES >> 20, show_default=True,
              help="Memory for BFS fields (least recently used evicted).")
@click.option("--json", "as_json", is_flag=True, help="Print the episode's stats as JSON.")
def lifelong(problem: str, horizon: int, scheduler: str, team: int | None, reassign: str, switch_penalty: int,
             execution: str, seed: int, field_cache_mb: int, as_json: bool) -> None:
    """Run a lifelong task-pool PROBLEM (a LoRR problem .json, or a scenario with meta.lifelong) for
    --horizon steps: free agents get open tasks from the scheduler, every agent takes one collision-free
    PIBT step per step (or, with --execution reference, one step of the paper's rules), a finished task
    reveals the next one. Prints tasks finished, throughput, service times, idle agent-steps, conflicts
    (0 under pibt), collisions and step times.
    """
    import json

    from ..fieldcache import CacheTooSmall
    from ..lifelong import LifelongOptions, run_lifelong

    try:
        opts = LifelongOptions(horizon=horizon, scheduler=scheduler, seed=seed,  # type: ignore[arg-type]
                               field_limit_bytes=field_cache_mb * 2**20, reassign=reassign,  # type: ignore[arg-type]
                               switch_penalty=switch_penalty, execution=execution)  # type: ignore[arg-type]
    except ValueError as exc:  # execution mapf (or another name): one line, exit 2
        raise click.UsageError(str(exc)) from None
    sc = _lifelong_scenario(problem, team)
    try:
        st = run_lifelong(sc, opts)
    except CacheTooSmall as exc:  # the robots' current errands need more fields than --field-cache-mb holds
        raise click.UsageError(f"{exc} (--field-cache-mb {field_cache_mb})") from None
    if as_json:
        click.echo(json.dumps(st.to_dict()))
        return
    svc = "-" if st.service_mean is None else f"{st.service_mean:.1f} (max {st.service_max})"
    click.echo(f"{Path(problem).name}: {st.agents} agents, pool {st.task_pool}, {scheduler}, {horizon} steps: "
               f"{st.tasks_finished} tasks ({st.errands_finished} errands), throughput {st.throughput:.3f}/step, "
               f"service {svc}, idle {st.idle_agent_steps} agent-steps, reassignments {st.reassignments}, "
               f"execution {st.execution}, conflicts {st.conflicts}, collisions {st.collisions}, "
               f"step {st.step_ms_mean:.1f} ms mean ({st.step_ms_max:.0f} max)")
    click.echo(st.field_cache, err=True)
    if st.notes:
        click.echo(st.notes, err=True)


COMMANDS = [convert, lifelong]
