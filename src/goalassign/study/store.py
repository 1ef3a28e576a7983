"""The study store: one SQLite file (``STUDY/study.sqlite``) per study folder.

Tables
    ``meta``          key -> value: the study file (JSON), the admin token, creation time.
    ``worlds``        world id -> position, practice flag, scenario JSON (the practice world is ``practice``).
    ``participants``  id (P001, ...) -> token (NULL for imported participants), condition, team,
                      world order, source (``link`` or ``import``).
    ``tasks``         one row per thing a participant answers: (participant, world, agent) with its
                      position in the participant's order, the time it was first shown, and the answer.

An answer is one ``UPDATE ... WHERE answer IS NULL`` in its own transaction: it is
stored exactly once (a second submission changes no row and is refused), and once
committed it survives a ``kill -9`` of the server (WAL journal). Tokens live only
in ``participants``; answers and exports name participants by id.
"""

from __future__ import annotations

import json
import secrets
import sqlite3
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..db import connect
from ..errors import InputError
from ..world import Scenario

STUDY_DB = "study.sqlite"
SCHEMA_VERSION = 1
PRACTICE = "practice"

SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT);
CREATE TABLE IF NOT EXISTS worlds (
    world TEXT PRIMARY KEY, position INTEGER NOT NULL, practice INTEGER NOT NULL DEFAULT 0,
    agents INTEGER NOT NULL, scenario TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS participants (
    id TEXT PRIMARY KEY, token TEXT UNIQUE, condition TEXT NOT NULL, team TEXT NOT NULL,
    world_order TEXT NOT NULL, source TEXT NOT NULL DEFAULT 'link', position INTEGER NOT NULL
);
CREATE TABLE IF NOT EXISTS tasks (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    participant TEXT NOT NULL REFERENCES participants(id), position INTEGER NOT NULL,
    world TEXT NOT NULL REFERENCES worlds(world), agent INTEGER, team TEXT NOT NULL,
    practice INTEGER NOT NULL DEFAULT 0,
    shown_at REAL, answered_at REAL, seconds REAL, answer TEXT,
    UNIQUE (participant, world, agent)
);
CREATE INDEX IF NOT EXISTS tasks_order ON tasks (participant, position);
CREATE INDEX IF NOT EXISTS tasks_episode ON tasks (team, world);
"""


@dataclass(frozen=True)
class Task:
    """One task row (``answer`` is the parsed JSON answer, or None while open)."""

    id: int
    participant: str
    position: int
    world: str
    agent: int | None
    team: str
    practice: bool
    shown_at: float | None
    answered_at: float | None
    seconds: float | None
    answer: Any

    @classmethod
    def from_row(cls, r: sqlite3.Row) -> Task:
        return cls(int(r["id"]), r["participant"], int(r["position"]), r["world"],
                   None if r["agent"] is None else int(r["agent"]), r["team"], bool(r["practice"]),
                   r["shown_at"], r["answered_at"], r["seconds"],
                   None if r["answer"] is None else json.loads(r["answer"]))


def new_token() -> str:
    """An unguessable URL-safe token (128 bits from :mod:`secrets`)."""
    return secrets.token_urlsafe(16)


class StudyStore:
    """A study store. Safe to share between threads: every statement runs under one lock."""

    def __init__(self, folder: str | Path, *, create: bool = False) -> None:
        self.folder = Path(folder)
        self.path = self.folder / STUDY_DB
        if not self.path.exists() and not create:
            raise InputError("not a study folder (no study.sqlite); run `goalassign study create` first",
                             self.folder)
        if create:
            self.folder.mkdir(parents=True, exist_ok=True)
        self.db = connect(self.path, check_same_thread=False)
        self.db.row_factory = sqlite3.Row
        self.lock = threading.RLock()
        with self.lock:
            self.db.executescript(SCHEMA)
            self.db.execute("INSERT OR IGNORE INTO meta VALUES ('schema_version', ?)", (str(SCHEMA_VERSION),))

    def close(self) -> None:
        with self.lock:
            self.db.close()

    def __enter__(self) -> StudyStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @contextmanager
    def transaction(self) -> Iterator[sqlite3.Connection]:
        with self.lock:
            self.db.execute("BEGIN IMMEDIATE")
            try:
                yield self.db
            except BaseException:
                self.db.execute("ROLLBACK")
                raise
            else:
                self.db.execute("COMMIT")

    def _all(self, sql: str, args: tuple[Any, ...] = ()) -> list[sqlite3.Row]:
        with self.lock:
            return list(self.db.execute(sql, args))

    # ---------------------------------------------------------------- meta
    def meta(self, key: str) -> str | None:
        rows = self._all("SELECT value FROM meta WHERE key=?", (key,))
        return None if not rows else rows[0]["value"]

    def config(self) -> Any:
        """The study file as stored (a :class:`~goalassign.study.config.StudyConfig`)."""
        from .config import StudyConfig

        return StudyConfig.model_validate_json(self.meta("config") or "{}")

    # ---------------------------------------------------------------- worlds
    def worlds(self, *, practice: bool = False) -> dict[str, Scenario]:
        """World id -> scenario, in study order (the practice world only if asked)."""
        rows = self._all("SELECT world, scenario FROM worlds WHERE practice<=? ORDER BY position",
                         (int(practice),))
        return {r["world"]: Scenario.from_dict(json.loads(r["scenario"]), name=r["world"]) for r in rows}

    def world_dicts(self) -> dict[str, dict[str, Any]]:
        """Scored world id -> scenario dict (as stored)."""
        rows = self._all("SELECT world, scenario FROM worlds WHERE practice=0 ORDER BY position")
        return {r["world"]: json.loads(r["scenario"]) for r in rows}

    # ---------------------------------------------------------------- participants
    def participant_by_token(self, token: str) -> dict[str, Any] | None:
        if not token or len(token) > 100:
            return None
        rows = self._all("SELECT * FROM participants WHERE token=?", (token,))
        return dict(rows[0]) if rows else None

    def participants(self) -> list[dict[str, Any]]:
        return [dict(r) for r in self._all("SELECT * FROM participants ORDER BY position, id")]

    # ---------------------------------------------------------------- tasks
    def tasks(self, *, participant: str | None = None, scored_only: bool = False) -> list[Task]:
        sql = "SELECT * FROM tasks"
        cond, args = [], []
        if participant is not None:
            cond.append("participant=?")
            args.append(participant)
        if scored_only:
            cond.append("practice=0")
        if cond:
            sql += " WHERE " + " AND ".join(cond)
        return [Task.from_row(r) for r in self._all(sql + " ORDER BY participant, position", tuple(args))]

    def task(self, task_id: int) -> Task | None:
        rows = self._all("SELECT * FROM tasks WHERE id=?", (task_id,))
        return Task.from_row(rows[0]) if rows else None

    def current_task(self, participant: str, *, show: bool = True) -> Task | None:
        """The participant's first unanswered task (None when done); ``show`` stamps its shown time."""
        with self.lock:
            rows = list(self.db.execute(
                "SELECT * FROM tasks WHERE participant=? AND answer IS NULL ORDER BY position LIMIT 1",
                (participant,)))
            if not rows:
                return None
            task = Task.from_row(rows[0])
            if show and task.shown_at is None:
                now = time.time()
                with self.transaction() as db:
                    db.execute("UPDATE tasks SET shown_at=? WHERE id=? AND shown_at IS NULL", (now, task.id))
                task = self.task(task.id) or task
            return task

    def counts(self, participant: str) -> tuple[int, int]:
        """(answered, total) scored tasks of a participant."""
        rows = self._all("SELECT COUNT(answer) AS a, COUNT(*) AS n FROM tasks WHERE participant=? AND practice=0",
                         (participant,))
        return int(rows[0]["a"]), int(rows[0]["n"])

    def store_answer(self, task_id: int, answer: Any, *, now: float | None = None) -> bool:
        """Store an answer in one transaction; False (and nothing changed) if it was already answered."""
        t = time.time() if now is None else now
        with self.transaction() as db:
            cur = db.execute(
                "UPDATE tasks SET answer=?, answered_at=?, "
                "seconds=CASE WHEN shown_at IS NULL THEN NULL ELSE MAX(0, ? - shown_at) END "
                "WHERE id=? AND answer IS NULL",
                (json.dumps(answer, separators=(",", ":")), t, t, task_id))
            return cur.rowcount == 1

    def declared(self, team: str, world: str, *, exclude_agent: int | None) -> dict[int, str]:
        """Agent -> first choice of the answered agent tasks of (team, world)."""
        out: dict[int, str] = {}
        for r in self._all("SELECT agent, answer FROM tasks WHERE team=? AND world=? AND answer IS NOT NULL "
                           "AND agent IS NOT NULL", (team, world)):
            if int(r["agent"]) != exclude_agent:
                ranking = json.loads(r["answer"]).get("ranking") or []
                if ranking:
                    out[int(r["agent"])] = str(ranking[0])
        return dict(sorted(out.items()))
