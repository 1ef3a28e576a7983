"""Study commands: create, serve, export, import, withdraw (human participants in the browser)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import click

from ..errors import InputError
from ..vocab import MAX_PARTICIPANTS, MAX_SEED, MAX_STUDY_WORLDS

if TYPE_CHECKING:
    import socket

#: What `study serve` says when it binds an address other machines can reach.
PUBLIC_WARNING = ("warning: serving beyond this machine: the participant links, the join link and the admin link "
                  "are the only credentials, and plain HTTP sends them in clear text; anyone who can reach this "
                  "port can open the join link. Put the server behind an HTTPS reverse proxy (docs/study.md, "
                  "'Running it online') and firewall the port.")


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
@click.option("--count", type=click.IntRange(1, MAX_STUDY_WORLDS), default=None,
              help="Generated worlds (with --preset). [default: 10]")
@click.option("--seed", type=click.IntRange(0, MAX_SEED), default=None,
              help="Seed of the generated worlds, the world orders and the condition assignment. [default: 0]")
@click.option("--participants", type=click.IntRange(1, MAX_PARTICIPANTS), default=None,
              help="Participant links. [default: 2]")
@click.option("--mode", type=click.Choice(["planner", "agent"]), default=None, help="[default: planner]")
@click.option("--condition", "--conditions", "conditions", multiple=True, metavar="NAME[:OPTS]",
              help="A condition, e.g. dist:distances or blind:no-distances,declared (repeatable). "
                   "[default: one condition showing distances]")
@click.option("--all-agents", is_flag=True, default=None,
              help="Agent mode: each participant plays every agent of a world in turn.")
@click.option("--team-size", type=click.IntRange(1, MAX_PARTICIPANTS), default=None,
              help="Agent mode: participants per team.")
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
    click.echo(f"join: {made.join_url}  (the single study link for a recruitment platform; kept in join.txt)")
    click.echo(f"admin: {made.admin_url}")
    click.echo(f"serve: goalassign study serve {made.folder}")


def _loopback(host: str) -> bool:
    """``host`` names this machine only (127.0.0.0/8, ::1 or localhost)."""
    import ipaddress

    if host.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _public_url(url: str | None, host: str) -> str | None:
    """The checked ``--public-url`` (required unless ``host`` is loopback)."""
    if url is None:
        if not _loopback(host):
            raise InputError(f"--host {host} serves beyond this machine: give --public-url https://... "
                             "(the address participants use, e.g. your reverse proxy's)")
        return None
    from urllib.parse import urlsplit

    parts = urlsplit(url)
    if parts.scheme not in ("http", "https") or not parts.hostname or parts.query or parts.fragment or any(
            c.isspace() for c in url):
        raise InputError(f"--public-url {url!r}: give an http(s) address such as https://study.example.org")
    return url.rstrip("/")


def _address(host: str, port: int) -> tuple[int, Any]:
    """(address family, socket address) of (host, port), or a one-line error for an unknown host."""
    import socket

    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
    except (socket.gaierror, UnicodeError, OSError) as exc:
        raise InputError(f"--host {host!r}: not an address of this machine ({exc.args[-1]})") from None
    return infos[0][0], infos[0][4]


def _listen(host: str, family: int, addr: Any) -> socket.socket:
    """A listening socket on ``addr``, or a one-line error (port in use, not local, no permission)."""
    import errno
    import socket

    sock = socket.socket(family, socket.SOCK_STREAM)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind(addr)
        sock.listen(2048)
    except OSError as exc:
        sock.close()
        why = {errno.EADDRINUSE: "the port is in use (is another server running?)",
               errno.EADDRNOTAVAIL: "not an address of this machine",
               errno.EACCES: "permission denied (ports below 1024 need root)"}.get(exc.errno or 0, exc.strerror)
        raise InputError(f"cannot serve on {host}:{addr[1]}: {why}") from None
    return sock


@study.command()
@click.argument("study_dir", type=click.Path(file_okay=False))
@click.option("--host", default="127.0.0.1", show_default=True,
              help="Address to bind (0.0.0.0 to accept other machines: needs --public-url).")
@click.option("--port", type=click.IntRange(0, 65535), default=8765, show_default=True)
@click.option("--public-url", default=None,
              help="The address participants use (behind a reverse proxy): printed links use it. "
                   "Required with a --host other than loopback.")
def serve(study_dir: str, host: str, port: int, public_url: str | None) -> None:
    """Serve the study: participant pages, the join link, the admin page and the JSON API (uvicorn)."""
    try:
        import uvicorn
    except ImportError:
        raise InputError("the study server needs starlette and uvicorn: pip install 'goalassign[study]'") from None
    from ..study.app import build_app

    family, addr = _address(host, port)
    public = _public_url(public_url, host)
    app = build_app(study_dir, public_url=public)
    state = app.state.study
    if not _loopback(host):
        click.echo(PUBLIC_WARNING, err=True)
    try:
        sock = _listen(host, family, addr)
    except InputError:
        state.close()
        raise
    shown = f"[{host}]" if ":" in host else host
    base = public or f"http://{shown}:{sock.getsockname()[1]}"
    click.echo(f"serving {study_dir} on http://{shown}:{sock.getsockname()[1]} "
               f"({len(state.store.participants())} participants)")
    if state.join_token:
        click.echo(f"join: {base}/join/{state.join_token}")
    click.echo(f"admin: {base}/admin/{state.admin_token}")
    config = uvicorn.Config(app, log_level="warning", access_log=False, limit_concurrency=1000,
                            timeout_graceful_shutdown=3, proxy_headers=public is not None)
    uvicorn.Server(config).run(sockets=[sock])


@study.command()
@click.argument("study_dir", type=click.Path(file_okay=False))
@click.argument("participant")
@click.option("--reason", default="withdrawn on request", show_default=True, help="Kept in the tombstone.")
@click.option("--replace/--no-replace", default=True, show_default=True,
              help="Deal the slot's design (condition, worlds, tasks) again as a new slot the join link gives out.")
def withdraw(study_dir: str, participant: str, reason: str, replace: bool) -> None:
    """Delete a participant's answers, platform ids and link; keep a tombstone (id, time, reason)."""
    from ..study.store import StudyStore

    if len(reason) > 500 or not reason.isprintable():
        raise InputError("--reason: at most 500 printable characters")
    with StudyStore(study_dir) as store:
        new = store.withdraw(participant, reason, replace=replace)
    again = f"; its slot is dealt again as {new}" if new else ""
    click.echo(f"{study_dir}: withdrew {participant} (answers and platform ids deleted; tombstone kept){again}")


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
