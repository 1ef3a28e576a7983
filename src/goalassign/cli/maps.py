"""Map commands: ``convert`` turns MovingAI benchmark files into a scenario file."""

from __future__ import annotations

from pathlib import Path

import click

from ..errors import InputError


@click.command()
@click.argument("map_file", metavar="MAP", type=click.Path(dir_okay=False))
@click.argument("scen_file", metavar="SCEN", type=click.Path(dir_okay=False))
@click.option("--agents", "n_agents", type=click.IntRange(1), required=True,
              help="K: the first K lines of SCEN become agents 1..K and goals A, B, ...")
@click.option("--out", type=click.Path(dir_okay=False), required=True,
              help="Scenario file to write (.yaml, .yml or .json).")
def convert(map_file: str, scen_file: str, n_agents: int, out: str) -> None:
    """Convert a MovingAI MAP (.map) and SCEN (.scen) pair into a scenario file.

    MovingAI's (x, y) counts y down from the top line; scenario cells are
    [row, col] with row 0 at the bottom, so row = height-1-y, col = x. A
    non-square map is padded with obstacles to a square of side max(height,
    width) (extra rows on top, extra columns on the right). Distances are
    recomputed by 4-connected BFS; the file's octile lengths are ignored.
    """
    from ..movingai import load_movingai
    from ..world import save_scenario

    sc = load_movingai(map_file, scen_file, n_agents)
    try:
        path = save_scenario(sc, Path(out))
    except OSError as exc:
        raise InputError(f"cannot write here: {exc.strerror or exc}", out) from None
    click.echo(f"wrote {path}: {sc.size}x{sc.size}, {sc.k} agents, {int(sc.obstacles.sum())} obstacles", err=True)


COMMANDS = [convert]
