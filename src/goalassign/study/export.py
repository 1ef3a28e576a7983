"""``goalassign study export`` and ``goalassign study import``: answers as CSV, both ways.

``answers.csv`` is in long format: one row per answered task of a scored or
attention-check world (practice answers are left out), with participant,
condition, world, agent (empty for a planner answer), answer (``1=A 2=C ...``
for an assignment, ``B>A>C`` for a ranking), seconds on the task (server
clock), the scores (static makespan, simulated makespan and failed; for an
agent ranking those of its team's episode, once every agent of the world is
ranked), then ``trial`` (the task's position in the participant's order, the
practice world being 0), ``kind`` (``scored`` or ``attention``),
``attention_passed``, the server times the task was first shown and answered
(``shown_at``, ``answered_at``: ISO 8601, UTC, milliseconds), the client's
response time ``client_ms`` (from the first paint of the picture to submit)
and ``client_time_flag`` (``implausible`` when the page sent a negative or
over-24-hour time, which is then left empty; ``missing`` when it sent none),
and the platform ids (``platform_pid``, ``platform_study``,
``platform_session``). No token is ever written; participants are named by
id. Withdrawn participants are left out of both files. The files are written
with mode 0600, since they hold platform ids.

Import reads assignments collected elsewhere (e.g. the reference's
spreadsheets saved as CSV): columns ``participant, world, agent, goal`` (one
row per agent; optional ``condition`` and ``seconds``). Each (participant,
world) must assign every agent of the world a distinct goal. Imported
participants get no link; their answers are scored like planner answers.
"""

from __future__ import annotations

import csv
import io
import json
import re
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from ..errors import InputError
from ..fileio import read_text, write_error
from ..world import Scenario, goal_label
from .answers import attention_passed
from .create import write_private
from .scoring import Scored, scored_episodes
from .store import StudyStore, Task

ANSWER_FIELDS = ("participant", "condition", "world", "agent", "answer", "seconds", "static_makespan",
                 "simulated_makespan", "failed", "optimal_makespan", "source", "trial", "kind", "attention_passed",
                 "shown_at", "answered_at", "client_ms", "client_time_flag", "platform_pid", "platform_study",
                 "platform_session")
PARTICIPANT_FIELDS = ("participant", "condition", "team", "source", "world_order", "answered", "tasks",
                      "platform_pid", "platform_study", "platform_session", "consent", "consent_at",
                      "comprehension_attempts", "comprehension_passed", "attention_passed", "attention_checks")
PLATFORM_FIELDS = ("platform_pid", "platform_study", "platform_session")


def _answer_text(answer: dict[str, object]) -> str:
    if "assignment" in answer:
        a = answer["assignment"]
        assert isinstance(a, dict)
        return " ".join(f"{k}={v}" for k, v in a.items())
    r = answer["ranking"]
    assert isinstance(r, list)
    return ">".join(str(x) for x in r)


def iso(t: float | None) -> str:
    """A server time as ISO 8601 in UTC with milliseconds (empty for None)."""
    if t is None:
        return ""
    return datetime.fromtimestamp(t, UTC).isoformat(timespec="milliseconds").replace("+00:00", "Z")


def _csv(fields: tuple[str, ...], rows: list[dict[str, Any]]) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(fields), lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    return buf.getvalue()


@dataclass
class _Snapshot:
    """Everything the export reads, in one read-only open of the store."""

    people: dict[str, dict[str, Any]]
    tasks: list[Task]
    episodes: list[Scored]
    checks: dict[str, Scenario]
    names: tuple[str | None, str | None, str | None]
    platform: dict[str, dict[str, str]] = field(default_factory=dict)


def _snapshot(folder: str | Path) -> _Snapshot:
    with StudyStore(folder, readonly=True) as store:
        cfg = store.config()
        people = {p["id"]: p for p in store.participants()}
        tasks = [t for t in store.tasks(scored_only=True, attention=True) if t.participant in people]
        every = store.worlds(attention=True)
        checks = {w: sc for w, sc in every.items() if sc.meta.get("attention")}
        episodes = [e for e in scored_episodes(store) if set(e.participants) <= set(people)]
    p = cfg.params()
    names = (None, None, None) if p is None else (p.pid, p.study, p.session)
    snap = _Snapshot(people, tasks, episodes, checks, names)
    for pid, person in people.items():
        given = json.loads(person.get("platform") or "{}")
        snap.platform[pid] = {col: str(given.get(n, "")) if n else "" for col, n in zip(PLATFORM_FIELDS, names,
                                                                                       strict=True)}
    return snap


def _answer_row(snap: _Snapshot, t: Task, e: Scored | None) -> dict[str, Any]:
    person = snap.people[t.participant]
    attention = t.world in snap.checks
    return {
        "participant": t.participant, "condition": person["condition"], "world": t.world,
        "agent": "" if t.agent is None else t.agent, "answer": _answer_text(t.answer),
        "seconds": "" if t.seconds is None else f"{t.seconds:.3f}",
        "static_makespan": "" if e is None or e.static_makespan is None else e.static_makespan,
        "simulated_makespan": "" if e is None else e.makespan,
        "failed": "" if e is None else int(e.failed),
        "optimal_makespan": "" if e is None or e.optimal is None else e.optimal,
        "source": person["source"], "trial": t.position, "kind": "attention" if attention else "scored",
        "attention_passed": int(attention_passed(snap.checks[t.world], t.answer, t.agent)) if attention else "",
        "shown_at": iso(t.shown_at), "answered_at": iso(t.answered_at),
        "client_ms": "" if t.client_ms is None else f"{t.client_ms:.0f}", "client_time_flag": t.client_flag or "",
        **snap.platform[t.participant],
    }


def _participant_row(snap: _Snapshot, pid: str) -> dict[str, Any]:
    p = snap.people[pid]
    mine = [t for t in snap.tasks if t.participant == pid]
    checks = [t for t in mine if t.world in snap.checks and t.answer is not None]
    attempts = json.loads(p.get("comprehension") or "[]")
    return {"participant": pid, "condition": p["condition"], "team": p["team"], "source": p["source"],
            "world_order": " ".join(json.loads(p["world_order"])),
            "answered": sum(t.answer is not None for t in mine if t.world not in snap.checks),
            "tasks": sum(1 for t in mine if t.world not in snap.checks), **snap.platform[pid],
            "consent": "" if p.get("consent") is None else int(p["consent"]), "consent_at": iso(p.get("consent_at")),
            "comprehension_attempts": len(attempts),
            "comprehension_passed": int(any(a.get("passed") for a in attempts)) if attempts else "",
            "attention_passed": sum(attention_passed(snap.checks[t.world], t.answer, t.agent) for t in checks),
            "attention_checks": len(checks)}


def export_answers(folder: str | Path, out: str | Path | None = None) -> list[Path]:
    """Write ``answers.csv`` and ``participants.csv`` (no tokens) into ``out`` (default: FOLDER/export)."""
    dest = Path(out) if out is not None else Path(folder) / "export"
    snap = _snapshot(folder)
    planner = {(e.participants[0], e.world): e for e in snap.episodes if e.label.startswith("Human (planner")}
    agent = {(p, e.world): e for e in snap.episodes if not e.label.startswith("Human (planner") for p in e.participants}
    rows = []
    for t in snap.tasks:
        if t.answer is not None:
            e = planner.get((t.participant, t.world)) if t.agent is None else agent.get((t.participant, t.world))
            rows.append(_answer_row(snap, t, None if t.world in snap.checks else e))
    if dest.exists() and not dest.is_dir():
        raise InputError("not a folder", dest)
    try:
        dest.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise write_error(exc, dest) from None
    answers = write_private(dest / "answers.csv", _csv(ANSWER_FIELDS, rows))
    plist = write_private(dest / "participants.csv",
                          _csv(PARTICIPANT_FIELDS, [_participant_row(snap, pid) for pid in snap.people]))
    return [answers, plist]


# --- import ---------------------------------------------------------------------------------------

_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,39}$")
#: Largest CSV field the import reads (a goal letter or an id is a few characters).
MAX_FIELD = 1000


@dataclass
class _Sheet:
    """The parsed import: (participant, world) -> agent -> goal, conditions and seconds."""

    groups: dict[tuple[str, str], dict[str, str]] = field(default_factory=dict)
    conds: dict[str, str] = field(default_factory=dict)
    seconds: dict[tuple[str, str], float] = field(default_factory=dict)


def _read_rows(src: Path) -> list[dict[str, str]]:
    """The CSV's rows (one-line errors for an empty file, missing columns, a huge field)."""
    text = read_text(src)
    reader = csv.DictReader(io.StringIO(text))
    try:
        rows = list(reader)
    except csv.Error as exc:
        raise InputError(f"line {reader.line_num + 1}: not CSV the import reads ({exc})", src) from None
    if not rows:
        raise InputError("no rows", src)
    missing = {"participant", "world", "agent", "goal"} - set(rows[0])
    if missing:
        raise InputError(f"missing column(s) {', '.join(sorted(missing))} (need participant, world, agent, goal)", src)
    for n, r in enumerate(rows, start=2):
        long = next((k for k, v in r.items() if isinstance(v, str) and len(v) > MAX_FIELD), None)
        if long is not None or None in r:
            what = f"field {long!r} over {MAX_FIELD} characters" if long is not None else "more fields than columns"
            raise InputError(f"line {n}: {what}", src)
    return rows


def _check_row(n: int, r: dict[str, str], sheet: _Sheet, worlds: dict[str, Scenario], known: dict[str, Any],
               conditions: list[str], src: Path) -> None:
    """Validate one row and add it to ``sheet`` (one-line error naming the line)."""
    pid, wid = (r.get("participant") or "").strip(), (r.get("world") or "").strip()
    agent, goal = (r.get("agent") or "").strip(), (r.get("goal") or "").strip().upper()
    if not _ID.match(pid):
        raise InputError(f"line {n}: participant {pid[:40]!r} is not an id (letters, digits, - _ .)", src)
    if pid in known and known[pid]["source"] != "import":
        raise InputError(f"line {n}: participant {pid!r} is a participant with a link in this study", src)
    if wid not in worlds:
        raise InputError(f"line {n}: no world {wid[:40]!r} in this study", src)
    sc = worlds[wid]
    if not agent.isdigit() or not 1 <= int(agent) <= sc.k:
        raise InputError(f"line {n}: agent {agent[:20]!r} is not 1..{sc.k} of world {wid}", src)
    if goal not in [goal_label(g) for g in range(sc.k)]:
        raise InputError(f"line {n}: goal {goal[:20]!r} is not a goal of world {wid}", src)
    a = sheet.groups.setdefault((pid, wid), {})
    if str(int(agent)) in a:
        raise InputError(f"line {n}: agent {agent} of world {wid} given twice for {pid}", src)
    if goal in a.values():
        raise InputError(f"line {n}: goal {goal} of world {wid} assigned twice by {pid}", src)
    a[str(int(agent))] = goal
    cond = (r.get("condition") or "").strip() or conditions[0]
    if cond not in conditions:
        raise InputError(f"line {n}: no condition {cond[:40]!r} in this study", src)
    if sheet.conds.setdefault(pid, cond) != cond:
        raise InputError(f"line {n}: participant {pid} is given two conditions", src)
    if (r.get("seconds") or "").strip():
        try:
            sheet.seconds[(pid, wid)] = float(r["seconds"])
        except ValueError:
            raise InputError(f"line {n}: seconds {r['seconds'][:20]!r} is not a number", src) from None


def _store_sheet(store: StudyStore, sheet: _Sheet, known: dict[str, Any]) -> list[str]:
    """Insert the new participants and their answers in one transaction; returns the new ids."""
    new_people = sorted({pid for pid, _ in sheet.groups if pid not in known})
    with store.transaction() as db:
        base = len(known)
        for i, pid in enumerate(new_people):
            db.execute("INSERT INTO participants (id, token, condition, team, world_order, source, position) "
                       "VALUES (?, NULL, ?, ?, ?, 'import', ?)",
                       (pid, sheet.conds[pid], pid, json.dumps(sorted({w for p, w in sheet.groups if p == pid})),
                        base + i))
        for pos, ((pid, wid), a) in enumerate(sorted(sheet.groups.items())):
            db.execute("INSERT INTO tasks (participant, position, world, agent, team, practice, answered_at, "
                       "seconds, answer) VALUES (?, ?, ?, NULL, ?, 0, NULL, ?, ?)",
                       (pid, pos, wid, pid, sheet.seconds.get((pid, wid)),
                        json.dumps({"assignment": dict(sorted(a.items(), key=lambda kv: int(kv[0])))})))
    return new_people


def import_answers(folder: str | Path, csv_path: str | Path) -> tuple[int, int]:
    """Store the assignments of ``csv_path``; returns (participants, assignments) added. All or nothing."""
    src = Path(csv_path)
    rows = _read_rows(src)
    with StudyStore(folder) as store:
        cfg = store.config()
        worlds = store.worlds()
        known = {p["id"]: p for p in store.participants(withdrawn=True)}
        sheet = _Sheet()
        for n, r in enumerate(rows, start=2):
            _check_row(n, r, sheet, worlds, known, [c.name for c in cfg.conditions], src)
        for (pid, wid), a in sheet.groups.items():
            if len(a) != worlds[wid].k:
                raise InputError(f"participant {pid}, world {wid}: {len(a)} of {worlds[wid].k} agents assigned", src)
        existing = {(t.participant, t.world) for t in store.tasks() if t.participant in known}
        dup = next((g for g in sheet.groups if g in existing), None)
        if dup is not None:
            raise InputError(f"participant {dup[0]}, world {dup[1]} is already in the study", src)
        return len(_store_sheet(store, sheet, known)), len(sheet.groups)
