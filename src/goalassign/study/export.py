"""``goalassign study export`` and ``goalassign study import``: answers as CSV, both ways.

``answers.csv`` has one row per answered scored task: participant, condition,
world, agent (empty for a planner answer), answer (``1=A 2=C ...`` for an
assignment, ``B>A>C`` for a ranking), seconds on the task, and the scores:
static makespan, simulated makespan and failed (for an agent ranking: those of
its team's episode, once every agent of the world is ranked). No token is ever
written; participants are named by id.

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
from pathlib import Path

from ..errors import InputError
from ..fileio import read_text, write_atomic
from ..world import goal_label
from .scoring import scored_episodes
from .store import StudyStore

ANSWER_FIELDS = ("participant", "condition", "world", "agent", "answer", "seconds", "static_makespan",
                 "simulated_makespan", "failed", "optimal_makespan", "source")
PARTICIPANT_FIELDS = ("participant", "condition", "team", "source", "world_order", "answered", "tasks")


def _answer_text(answer: dict[str, object]) -> str:
    if "assignment" in answer:
        a = answer["assignment"]
        assert isinstance(a, dict)
        return " ".join(f"{k}={v}" for k, v in a.items())
    r = answer["ranking"]
    assert isinstance(r, list)
    return ">".join(str(x) for x in r)


def export_answers(folder: str | Path, out: str | Path | None = None) -> list[Path]:
    """Write ``answers.csv`` and ``participants.csv`` (no tokens) into ``out`` (default: FOLDER/export)."""
    dest = Path(out) if out is not None else Path(folder) / "export"
    with StudyStore(folder) as store:
        people = {p["id"]: p for p in store.participants()}
        episodes = scored_episodes(store)
        tasks = store.tasks(scored_only=True)
    planner = {(e.participants[0], e.world): e for e in episodes if e.label.startswith("Human (planner")}
    agent = {(p, e.world): e for e in episodes if not e.label.startswith("Human (planner") for p in e.participants}
    dest.mkdir(parents=True, exist_ok=True)
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(ANSWER_FIELDS), lineterminator="\n")
    w.writeheader()
    for t in tasks:
        if t.answer is None:
            continue
        e = planner.get((t.participant, t.world)) if t.agent is None else agent.get((t.participant, t.world))
        w.writerow({
            "participant": t.participant, "condition": people[t.participant]["condition"], "world": t.world,
            "agent": "" if t.agent is None else t.agent, "answer": _answer_text(t.answer),
            "seconds": "" if t.seconds is None else f"{t.seconds:.3f}",
            "static_makespan": "" if e is None or e.static_makespan is None else e.static_makespan,
            "simulated_makespan": "" if e is None else e.makespan,
            "failed": "" if e is None else int(e.failed),
            "optimal_makespan": "" if e is None or e.optimal is None else e.optimal,
            "source": people[t.participant]["source"],
        })
    answers = write_atomic(dest / "answers.csv", buf.getvalue())
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(PARTICIPANT_FIELDS), lineterminator="\n")
    w.writeheader()
    for pid, p in people.items():
        mine = [t for t in tasks if t.participant == pid]
        w.writerow({"participant": pid, "condition": p["condition"], "team": p["team"], "source": p["source"],
                    "world_order": " ".join(json.loads(p["world_order"])),
                    "answered": sum(t.answer is not None for t in mine), "tasks": len(mine)})
    plist = write_atomic(dest / "participants.csv", buf.getvalue())
    return [answers, plist]


_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,39}$")


def import_answers(folder: str | Path, csv_path: str | Path) -> tuple[int, int]:
    """Store the assignments of ``csv_path``; returns (participants, assignments) added. All or nothing."""
    src = Path(csv_path)
    rows = list(csv.DictReader(io.StringIO(read_text(src))))
    need = {"participant", "world", "agent", "goal"}
    if not rows:
        raise InputError("no rows", src)
    missing = need - set(rows[0])
    if missing:
        raise InputError(f"missing column(s) {', '.join(sorted(missing))} (need participant, world, agent, goal)", src)
    with StudyStore(folder) as store:
        cfg = store.config()
        worlds = store.worlds()
        known = {p["id"]: p for p in store.participants()}
        groups: dict[tuple[str, str], dict[str, str]] = {}
        conds: dict[str, str] = {}
        seconds: dict[tuple[str, str], float] = {}
        default_cond = cfg.conditions[0].name
        for n, r in enumerate(rows, start=2):
            pid, wid = (r.get("participant") or "").strip(), (r.get("world") or "").strip()
            agent, goal = (r.get("agent") or "").strip(), (r.get("goal") or "").strip().upper()
            if not _ID.match(pid):
                raise InputError(f"line {n}: participant {pid!r} is not an id (letters, digits, - _ .)", src)
            if pid in known and known[pid]["source"] != "import":
                raise InputError(f"line {n}: participant {pid!r} is a participant with a link in this study", src)
            if wid not in worlds:
                raise InputError(f"line {n}: no world {wid!r} in this study", src)
            sc = worlds[wid]
            if not agent.isdigit() or not 1 <= int(agent) <= sc.k:
                raise InputError(f"line {n}: agent {agent!r} is not 1..{sc.k} of world {wid}", src)
            if goal not in [goal_label(g) for g in range(sc.k)]:
                raise InputError(f"line {n}: goal {goal!r} is not a goal of world {wid}", src)
            a = groups.setdefault((pid, wid), {})
            if str(int(agent)) in a:
                raise InputError(f"line {n}: agent {agent} of world {wid} given twice for {pid}", src)
            if goal in a.values():
                raise InputError(f"line {n}: goal {goal} of world {wid} assigned twice by {pid}", src)
            a[str(int(agent))] = goal
            cond = (r.get("condition") or "").strip() or default_cond
            if cond not in [c.name for c in cfg.conditions]:
                raise InputError(f"line {n}: no condition {cond!r} in this study", src)
            if conds.setdefault(pid, cond) != cond:
                raise InputError(f"line {n}: participant {pid} is given two conditions", src)
            if (r.get("seconds") or "").strip():
                try:
                    seconds[(pid, wid)] = float(r["seconds"])
                except ValueError:
                    raise InputError(f"line {n}: seconds {r['seconds']!r} is not a number", src) from None
        for (pid, wid), a in groups.items():
            if len(a) != worlds[wid].k:
                raise InputError(f"participant {pid}, world {wid}: {len(a)} of {worlds[wid].k} agents assigned", src)
        existing = {(t.participant, t.world) for t in store.tasks() if t.participant in known}
        dup = next((g for g in groups if g in existing), None)
        if dup is not None:
            raise InputError(f"participant {dup[0]}, world {dup[1]} is already in the study", src)
        new_people = sorted({pid for pid, _ in groups if pid not in known})
        with store.transaction() as db:
            base = len(known)
            for i, pid in enumerate(new_people):
                db.execute("INSERT INTO participants (id, token, condition, team, world_order, source, position) "
                           "VALUES (?, NULL, ?, ?, ?, 'import', ?)",
                           (pid, conds[pid], pid, json.dumps(sorted({w for p, w in groups if p == pid})), base + i))
            for pos, ((pid, wid), a) in enumerate(sorted(groups.items())):
                db.execute("INSERT INTO tasks (participant, position, world, agent, team, practice, answered_at, "
                           "seconds, answer) VALUES (?, ?, ?, NULL, ?, 0, NULL, ?, ?)",
                           (pid, pos, wid, pid, seconds.get((pid, wid)),
                            json.dumps({"assignment": dict(sorted(a.items(), key=lambda kv: int(kv[0])))})))
    return len(new_people), len(groups)
