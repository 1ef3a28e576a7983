"""Study commands: create, serve, export, import (human participants in the browser)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click

from ..errors import InputError


@click.group()
def study() -> None:
    """Run the worlds as a study with people: planner or agent mode, in the browser.

    `study create` writes a study folder with participant links, `study serve`
    runs the web application, `study export` writes answers.csv, and
    `goalassign report STUDY` scores the answers beside Optimal, Greedy and
    Random (or beside an experiment's rows: `goalassign report RUNS --study STUDY`).
    """


def _conditions(values: tuple[str, ...]) -> list[dict[str, Any]]:
    out = []
    for v in values:
        name, _, opts = v.partition(":")
        cond: dict[str, Any] = {"name": name}
        for opt in filter(None, opts.split(",")):
            if opt in ("distances", "no-distances"):
                cond["distances"] = opt == "distances"
            elif opt in ("declared", "no-others"):
                cond["others"] = "declared" if opt == "declared" else "none"
            else:
                raise InputError(f"--condition {v!r}: unknown option {opt!r} "
                                 "(use distances, no-distances, declared, no-others)")
        out.append(cond)
    return out


@study.command()
@click.argument("study_file", required=False, type=click.Path(dir_okay=False))
@click.option("--worlds", "worlds_dir", type=click.Path(file_okay=False), default=None,
              help="Folder of scenario files (instead of --preset).")
@click.option("--preset", default=None, help="Generator preset, e.g. paper.")
@click.option("--count", type=click.IntRange(1), default=None, help="Generated worlds (with --preset). [default: 10]")
@click.option("--seed", type=click.IntRange(0), default=None,
              help="Seed of the generated worlds, the world orders and the condition assignment. [default: 0]")
@click.option("--participants", type=click.IntRange(1), default=None, help="Participant links. [default: 2]")
@click.option("--mode", type=click.Choice(["planner", "agent"]), default=None, help="[default: planner]")
@click.option("--condition", "--conditions", "conditions", multiple=True, metavar="NAME[:OPTS]",
              help="A condition, e.g. dist:distances or blind:no-distances,declared (repeatable). "
                   "[default: one condition showing distances]")
@click.option("--all-agents", is_flag=True, default=None,
              help="Agent mode: each participant plays every agent of a world in turn.")
@click.option("--team-size", type=click.IntRange(1), default=None, help="Agent mode: participants per team.")
@click.option("--no-practice", is_flag=True, default=False, help="No practice world.")
@click.option("--title", default=None, help="Title shown to participants.")
@click.option("--base-url", default=None, help="Address in participants.csv. [default: http://127.0.0.1:8765]")
@click.option("--out", type=click.Path(file_okay=False), required=True, help="The new study folder.")
def create(study_file: str | None, worlds_dir: str | None, preset: str | None, count: int | None,
           seed: int | None, participants: int | None, mode: str | None, conditions: tuple[str, ...],
           all_agents: bool | None, team_size: int | None, no_practice: bool, title: str | None,
           base_url: str | None, out: str) -> None:
    """Create a study folder: store, images, participants.csv (links) and admin.txt.

    Give a STUDY_FILE (YAML, see docs/study.md) or flags; flags override the file.
    """
    from ..fileio import read_data
    from ..study.config import parse_study
    from ..study.create import create_study

    data: dict[str, Any] = {}
    if study_file:
        loaded = read_data(study_file)
        if not isinstance(loaded, dict):
            raise InputError("a study file must be a mapping", study_file)
        data = dict(loaded)
    if worlds_dir and preset:
        raise InputError("give --worlds or --preset, not both")
    if worlds_dir:
        data["worlds"] = {"dir": str(Path(worlds_dir).resolve())}
    elif preset or "worlds" not in data:
        data["worlds"] = {"preset": preset or "paper", "count": count or 10, "seed": seed or 0}
    elif isinstance(data["worlds"], dict) and data["worlds"].get("preset"):
        data["worlds"] = {**data["worlds"], **({"count": count} if count else {}),
                          **({"seed": seed} if seed is not None else {})}
    for key, value in (("seed", seed), ("participants", participants), ("mode", mode), ("team_size", team_size),
                       ("title", title), ("base_url", base_url)):
        if value is not None:
            data[key] = value
    if conditions:
        data["conditions"] = _conditions(conditions)
    if all_agents:
        data["agents_per_participant"] = "all"
    if no_practice:
        data["practice"] = False
    cfg = parse_study(data, study_file)
    made = create_study(cfg, out)
    click.echo(f"{made.folder}: {made.participants} participants, {made.worlds} worlds, {made.tasks} tasks ({cfg.mode})")
    click.echo(f"links: {made.participants_csv}")
    click.echo(f"admin: {made.admin_url}")
    click.echo(f"serve: goalassign study serve {made.folder}")


@study.command()
@click.argument("study_dir", type=click.Path(file_okay=False))
@click.option("--host", default="127.0.0.1", show_default=True,
              help="Address to bind (0.0.0.0 to accept other machines).")
@click.option("--port", type=click.IntRange(0, 65535), default=8765, show_default=True)
def serve(study_dir: str, host: str, port: int) -> None:
    """Serve the study: participant pages, the admin page and the JSON API (uvicorn)."""
    try:
        import uvicorn
    except ImportError:
        raise InputError("the study server needs starlette and uvicorn: pip install 'goalassign[study]'") from None
    from ..study.app import build_app

    app = build_app(study_dir)
    state = app.state.study
    shown = f"[{host}]" if ":" in host else host
    click.echo(f"serving {study_dir} on http://{shown}:{port} ({len(state.store.participants())} participants)")
    click.echo(f"admin: http://{shown}:{port}/admin/{state.admin_token}", err=False)
    uvicorn.run(app, host=host, port=port, log_level="warning", access_log=False,
                limit_concurrency=1000, timeout_graceful_shutdown=3)


@study.command()
@click.argument("study_dir", type=click.Path(file_okay=False))
@click.option("--out", type=click.Path(file_okay=False), default=None, help="Folder. [default: STUDY/export]")
def export(study_dir: str, out: str | None) -> None:
    """Write answers.csv (one row per answer, scored) and participants.csv (no tokens)."""
    from ..study.export import export_answers

    for p in export_answers(study_dir, out):
        click.echo(str(p))


@study.command(name="import")
@click.argument("answers_csv", type=click.Path(dir_okay=False))
@click.option("--study", "study_dir", type=click.Path(file_okay=False), required=True,
              help="The study whose worlds the answers are for.")
def import_(answers_csv: str, study_dir: str) -> None:
    """Add assignments collected elsewhere (CSV: participant, world, agent, goal)."""
    from ..study.export import import_answers

    people, n = import_answers(study_dir, answers_csv)
    click.echo(f"imported {n} assignment(s) of {people} new participant(s) into {study_dir}")


COMMANDS = [study]
