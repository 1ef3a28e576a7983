"""Map commands: ``convert`` turns MovingAI benchmark files, or a LoRR problem, into a scenario file."""

from __future__ import annotations

from pathlib import Path

import click

from ..errors import InputError


@click.command()
@click.argument("map_file", metavar="MAP|PROBLEM", type=click.Path(dir_okay=False))
@click.argument("scen_file", metavar="[SCEN]", type=click.Path(dir_okay=False), required=False)
@click.option("--agents", "n_agents", type=click.IntRange(1), default=None,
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


COMMANDS = [convert]
