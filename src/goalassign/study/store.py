"""The study store: one SQLite file (``STUDY/study.sqlite``) per study folder.

Tables
    ``meta``          key -> value: the study file (JSON), the admin token, the join link's secret,
                      the consent text, creation time.
    ``worlds``        world id -> position, practice and attention flags, scenario JSON (the practice
                      world is ``practice``, attention-check worlds are ``attention-N``).
    ``participants``  id (P001, ...) -> token (NULL for imported or withdrawn participants), condition,
                      team, world order, source (``link`` or ``import``), the platform ids
                      (``platform_pid`` and the ``platform`` JSON), when the slot was claimed, the
                      consent choice and time, and the comprehension attempts (JSON).
    ``tasks``         one row per thing a participant answers: (participant, world, agent) with its
                      position in the participant's order (the trial), the server times it was first
                      shown and answered, the client's response time in ms (``client_ms``, NULL and
                      ``client_flag='implausible'`` when the page sent a value that cannot be true),
                      the idempotency key of the submit that stored it, and the answer.
    ``withdrawals``   the tombstones of withdrawn participants: id, time, reason.

An answer is one ``UPDATE ... WHERE answer IS NULL`` in its own transaction: it is
stored exactly once (a second submission changes no row and is refused; a retry
carrying the same idempotency key gets the first one's answer back), and once
committed it survives a ``kill -9`` of the server (WAL journal). Tokens live only
in ``participants``; answers and exports name participants by id.

Faults
    The file carries ``PRAGMA application_id`` :data:`APPLICATION_ID` and ``user_version``
    :data:`SCHEMA_VERSION`, and passes ``PRAGMA quick_check`` before anything else is
    done. A damaged, empty, foreign or newer file, or a folder in its place, is refused in
    one line (:class:`~goalassign.errors.InputError`) and never written to. Exports and
    reports open it read-only. A study made before the application id existed (schema 1)
    is recognised by its tables and migrated forward when opened for writing; a read-only
    open migrates an in-memory copy, so the file keeps its bytes. The file is created with
    mode 0600 (SQLite gives its ``-wal`` and ``-shm`` files the same mode): it holds the tokens.
"""

from __future__ import annotations

import json
import os
import secrets
import sqlite3
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..db import connect
from ..errors import InputError
from ..world import Scenario

STUDY_DB = "study.sqlite"
#: ``PRAGMA user_version`` of the stores this code writes (2: platform ids, consent, checks, timing).
SCHEMA_VERSION = 2
#: ``PRAGMA application_id`` of a goalassign study store (the bytes "GoSt").
APPLICATION_ID = int.from_bytes(b"GoSt", "big")
#: Tables every study store has (how a schema-1 store, from before the application id, is recognised).
STUDY_TABLES = frozenset({"meta", "worlds", "participants", "tasks"})
PRACTICE = "practice"

SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT);
CREATE TABLE IF NOT EXISTS worlds (
    world TEXT PRIMARY KEY, position INTEGER NOT NULL, practice INTEGER NOT NULL DEFAULT 0,
    agents INTEGER NOT NULL, scenario TEXT NOT NULL, attention INTEGER NOT NULL DEFAULT 0
);
CREATE TABLE IF NOT EXISTS participants (
    id TEXT PRIMARY KEY, token TEXT UNIQUE, condition TEXT NOT NULL, team TEXT NOT NULL,
    world_order TEXT NOT NULL, source TEXT NOT NULL DEFAULT 'link', position INTEGER NOT NULL,
    platform_pid TEXT, platform TEXT, claimed_at REAL, consent INTEGER, consent_at REAL, comprehension TEXT
);
CREATE TABLE IF NOT EXISTS tasks (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    participant TEXT NOT NULL REFERENCES participants(id), position INTEGER NOT NULL,
    world TEXT NOT NULL REFERENCES worlds(world), agent INTEGER, team TEXT NOT NULL,
    practice INTEGER NOT NULL DEFAULT 0,
    shown_at REAL, answered_at REAL, seconds REAL, answer TEXT,
    attention INTEGER NOT NULL DEFAULT 0, client_ms REAL, client_flag TEXT, answer_key TEXT,
    UNIQUE (participant, world, agent)
);
CREATE TABLE IF NOT EXISTS withdrawals (participant TEXT PRIMARY KEY, withdrawn_at REAL NOT NULL, reason TEXT);
"""

#: Columns added since schema 1: (table, column, declaration).
ADDED_COLUMNS = (
    ("worlds", "attention", "INTEGER NOT NULL DEFAULT 0"),
    ("participants", "platform_pid", "TEXT"), ("participants", "platform", "TEXT"),
    ("participants", "claimed_at", "REAL"), ("participants", "consent", "INTEGER"),
    ("participants", "consent_at", "REAL"), ("participants", "comprehension", "TEXT"),
    ("tasks", "attention", "INTEGER NOT NULL DEFAULT 0"), ("tasks", "client_ms", "REAL"),
    ("tasks", "client_flag", "TEXT"), ("tasks", "answer_key", "TEXT"),
)

INDEXES = """
CREATE INDEX IF NOT EXISTS tasks_order ON tasks (participant, position);
CREATE INDEX IF NOT EXISTS tasks_episode ON tasks (team, world);
CREATE UNIQUE INDEX IF NOT EXISTS participants_platform ON participants (platform_pid)
    WHERE platform_pid IS NOT NULL;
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
    attention: bool = False
    client_ms: float | None = None
    client_flag: str | None = None
    answer_key: str | None = None

    @classmethod
    def from_row(cls, r: sqlite3.Row) -> Task:
        return cls(int(r["id"]), r["participant"], int(r["position"]), r["world"],
                   None if r["agent"] is None else int(r["agent"]), r["team"], bool(r["practice"]),
                   r["shown_at"], r["answered_at"], r["seconds"],
                   None if r["answer"] is None else json.loads(r["answer"]),
                   bool(r["attention"]), r["client_ms"], r["client_flag"], r["answer_key"])


def new_token() -> str:
    """An unguessable URL-safe token (128 bits from :mod:`secrets`)."""
    return secrets.token_urlsafe(16)


def _why(exc: sqlite3.Error) -> str:
    """A short reason for an SQLite error."""
    msg = str(exc).lower()
    if "not a database" in msg or "malformed" in msg or "corrupt" in msg:
        return "the file is damaged or not an SQLite database"
    if "readonly" in msg or "read-only" in msg:
        return "read-only file or file system"
    if "full" in msg:
        return "no space left on the device"
    if "locked" in msg or "busy" in msg:
        return "locked by another process for too long"
    if "unable to open" in msg:
        return "cannot open the file (no permission)"
    return " ".join(str(exc).split())[:80] or type(exc).__name__


def create_private(path: Path) -> None:
    """Create ``path`` empty with mode 0600 unless it exists (files that hold tokens)."""
    fd = os.open(path, os.O_CREAT | os.O_WRONLY, 0o600)
    os.close(fd)


class StudyStore:
    """A study store. Safe to share between threads: every statement runs under one lock.

    ``readonly`` opens the file without ever writing it (exports, reports); ``clock``
    gives the server times stored with consent, display and answers (tests fix it).
    Every problem with the file is a one-line :class:`~goalassign.errors.InputError`.
    """

    def __init__(self, folder: str | Path, *, create: bool = False, readonly: bool = False,
                 clock: Callable[[], float] = time.time) -> None:
        self.folder = Path(folder)
        self.path = self.folder / STUDY_DB
        self.readonly = readonly and not create
        self.clock = clock
        self.lock = threading.RLock()
        self._old = False
        if not self.path.exists() and not create:
            raise InputError("not a study folder (no study.sqlite); run `goalassign study create` first",
                             self.folder)
        if self.path.exists() and not self.path.is_file():
            raise InputError("not a study store (study.sqlite is not a regular file)", self.path)
        if create:
            try:
                self.folder.mkdir(parents=True, exist_ok=True)
                create_private(self.path)
            except OSError as exc:
                raise InputError(f"cannot create the study store: {exc.strerror or exc}", self.path) from None
        self._new = create and self.path.stat().st_size == 0
        try:
            if not self._new:
                self._inspect()
            self.db = connect(self.path, readonly=self.readonly, check_same_thread=False)
            self.db.row_factory = sqlite3.Row
            if self.readonly and self._old:
                self.db = self._memory_copy()
            if not self.readonly or self._old:
                self._migrate()
        except sqlite3.Error as exc:
            raise InputError(f"cannot open the study store: {_why(exc)}", self.path) from None

    def _inspect(self) -> None:
        """Check the file before any connection that could write to it (or create its ``-wal``/``-shm``).

        The header is read first (SQLite's magic string; a file shorter than the pages its header
        counts is truncated), then :meth:`_check` runs on an ``immutable`` read-only connection
        (which creates no side files) unless a ``-wal`` file shows that a server may be writing.
        """
        try:
            with self.path.open("rb") as fh:
                head = fh.read(100)
            size = self.path.stat().st_size
        except OSError as exc:
            raise InputError(f"cannot read the study store: {exc.strerror or exc}", self.path) from None
        wal = self.path.with_name(self.path.name + "-wal").exists()
        if not head:
            raise InputError("not a goalassign study store (an empty file); goalassign leaves it as it is", self.path)
        if len(head) < 100 or not head.startswith(b"SQLite format 3\x00"):
            raise InputError("not a goalassign study store (not an SQLite database); goalassign leaves it as it is",
                             self.path)
        page = int.from_bytes(head[16:18], "big") or 1
        pages = int.from_bytes(head[28:32], "big")
        if not wal and head[24:28] == head[92:96] and size < pages * (65536 if page == 1 else page):
            raise InputError("the study store is truncated (shorter than its header says); goalassign leaves it "
                             "as it is: restore it from a backup", self.path)
        uri = self.path.resolve().as_uri() + ("?mode=ro" if wal else "?mode=ro&immutable=1")
        con = sqlite3.connect(uri, uri=True, isolation_level=None)
        try:
            self._check(con)
        finally:
            con.close()

    def _check(self, con: sqlite3.Connection) -> None:
        """Refuse, before anything is written, a file that is not an intact goalassign study store."""
        try:
            ok = [r[0] for r in con.execute("PRAGMA quick_check")]
            app = int(con.execute("PRAGMA application_id").fetchone()[0])
            version = int(con.execute("PRAGMA user_version").fetchone()[0])
            tables = {r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type='table'")}
        except sqlite3.Error as exc:
            raise InputError(f"not a goalassign study store ({_why(exc)}); goalassign leaves it as it is",
                             self.path) from None
        if ok != ["ok"]:
            raise InputError("the study store is damaged (PRAGMA quick_check failed); goalassign leaves it "
                             "as it is: restore it from a backup", self.path)
        if app == APPLICATION_ID and tables >= STUDY_TABLES:
            if version > SCHEMA_VERSION:
                raise InputError(f"study store of a newer goalassign (schema {version}, this one reads "
                                 f"{SCHEMA_VERSION}); upgrade goalassign", self.path)
            self._old = version < SCHEMA_VERSION
            return
        if app == 0 and tables >= STUDY_TABLES and "config" in {
                r[0] for r in con.execute("SELECT key FROM meta")}:
            self._old = True  # schema 1: a study from before the application id
            return
        if app == 0 and not tables and self._new:
            return  # the file `create` just made
        what = "an empty database" if app == 0 and not tables else "another program's SQLite database"
        raise InputError(f"not a goalassign study store ({what}); goalassign leaves it as it is", self.path)

    def _memory_copy(self) -> sqlite3.Connection:
        """An in-memory copy of the read-only file (an old schema is migrated there, not on disk)."""
        mem = sqlite3.connect(":memory:", check_same_thread=False, isolation_level=None)
        self.db.backup(mem)
        self.db.close()
        mem.row_factory = sqlite3.Row
        return mem

    def _migrate(self) -> None:
        """Create the tables, add the columns of later schemas, stamp the application id and version."""
        with self.lock:
            self.db.execute("BEGIN IMMEDIATE")
            try:
                for stmt in SCHEMA.split(";"):
                    if stmt.strip():
                        self.db.execute(stmt)
                for table, col, decl in ADDED_COLUMNS:
                    if col not in {r[1] for r in self.db.execute(f"PRAGMA table_info({table})")}:
                        self.db.execute(f"ALTER TABLE {table} ADD COLUMN {col} {decl}")
                for stmt in INDEXES.split(";"):
                    if stmt.strip():
                        self.db.execute(stmt)
                self.db.execute("INSERT OR REPLACE INTO meta VALUES ('schema_version', ?)", (str(SCHEMA_VERSION),))
                self.db.execute(f"PRAGMA application_id={APPLICATION_ID}")
                self.db.execute(f"PRAGMA user_version={SCHEMA_VERSION}")
            except BaseException:
                self.db.execute("ROLLBACK")
                raise
            self.db.execute("COMMIT")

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
            try:
                return list(self.db.execute(sql, args))
            except sqlite3.DatabaseError as exc:
                raise InputError(f"cannot read the study store: {_why(exc)}", self.path) from None

    # ---------------------------------------------------------------- meta
    def meta(self, key: str) -> str | None:
        rows = self._all("SELECT value FROM meta WHERE key=?", (key,))
        return None if not rows else rows[0]["value"]

    def config(self) -> Any:
        """The study file as stored (a :class:`~goalassign.study.config.StudyConfig`)."""
        from pydantic import ValidationError

        from .config import StudyConfig

        try:
            return StudyConfig.model_validate_json(self.meta("config") or "{}")
        except ValidationError:
            raise InputError("the study file stored in the study store is damaged", self.path) from None

    # ---------------------------------------------------------------- worlds
    def worlds(self, *, practice: bool = False, attention: bool = False) -> dict[str, Scenario]:
        """World id -> scenario, in study order (the practice and attention worlds only if asked)."""
        rows = self._all("SELECT world, scenario FROM worlds WHERE practice<=? AND attention<=? ORDER BY position",
                         (int(practice), int(attention)))
        return {r["world"]: Scenario.from_dict(json.loads(r["scenario"]), name=r["world"]) for r in rows}

    def world_dicts(self) -> dict[str, dict[str, Any]]:
        """Scored world id -> scenario dict (as stored)."""
        rows = self._all("SELECT world, scenario FROM worlds WHERE practice=0 AND attention=0 ORDER BY position")
        return {r["world"]: json.loads(r["scenario"]) for r in rows}

    # ---------------------------------------------------------------- participants
    def participant_by_token(self, token: str) -> dict[str, Any] | None:
        if not token or len(token) > 100:
            return None
        rows = self._all("SELECT * FROM participants WHERE token=?", (token,))
        return dict(rows[0]) if rows else None

    def participant(self, pid: str) -> dict[str, Any] | None:
        rows = self._all("SELECT * FROM participants WHERE id=?", (pid,))
        return dict(rows[0]) if rows else None

    def participants(self, *, withdrawn: bool = False) -> list[dict[str, Any]]:
        """Every participant in order (withdrawn ones only if asked)."""
        sql = "SELECT * FROM participants"
        if not withdrawn:
            sql += " WHERE id NOT IN (SELECT participant FROM withdrawals)"
        return [dict(r) for r in self._all(sql + " ORDER BY position, id")]

    def withdrawals(self) -> list[dict[str, Any]]:
        return [dict(r) for r in self._all("SELECT * FROM withdrawals ORDER BY withdrawn_at, participant")]

    def join(self, platform_pid: str | None, params: dict[str, str]) -> str | None:
        """The token of the slot for a visitor of the join link (None when the study is full).

        The same ``platform_pid`` always gets the same slot. A new visitor takes the first
        free slot of the condition with the fewest slots taken so far, all in one transaction.
        """
        with self.transaction() as db:
            if platform_pid is not None:
                row = db.execute("SELECT token FROM participants WHERE platform_pid=?", (platform_pid,)).fetchone()
                if row is not None:
                    return row["token"]
            taken = {r[0]: r[1] for r in db.execute(
                "SELECT condition, COUNT(*) FROM participants WHERE claimed_at IS NOT NULL GROUP BY condition")}
            free = db.execute("SELECT id, token, condition, position FROM participants WHERE source='link' "
                              "AND token IS NOT NULL AND claimed_at IS NULL ORDER BY position").fetchall()
            if not free:
                return None
            slot = min(free, key=lambda r: (taken.get(r["condition"], 0), r["position"]))
            db.execute("UPDATE participants SET claimed_at=?, platform_pid=?, platform=? WHERE id=?",
                       (self.clock(), platform_pid, json.dumps(params) if params else None, slot["id"]))
            return str(slot["token"])

    def claim(self, pid: str) -> None:
        """Mark a slot as taken the first time its own link is used (so the join link skips it)."""
        with self.transaction() as db:
            db.execute("UPDATE participants SET claimed_at=? WHERE id=? AND claimed_at IS NULL", (self.clock(), pid))

    def record_consent(self, pid: str, consent: bool) -> bool:
        """Store the first consent choice with its time; returns the choice that stands."""
        with self.transaction() as db:
            db.execute("UPDATE participants SET consent=?, consent_at=?, claimed_at=COALESCE(claimed_at, ?) "
                       "WHERE id=? AND consent IS NULL", (int(consent), self.clock(), self.clock(), pid))
            row = db.execute("SELECT consent FROM participants WHERE id=?", (pid,)).fetchone()
            return bool(row["consent"])

    def record_comprehension(self, pid: str, answers: list[int], passed: bool) -> int:
        """Append one comprehension attempt; returns the number of attempts."""
        with self.transaction() as db:
            row = db.execute("SELECT comprehension FROM participants WHERE id=?", (pid,)).fetchone()
            attempts = json.loads(row["comprehension"] or "[]")
            attempts.append({"at": self.clock(), "answers": answers, "passed": passed})
            db.execute("UPDATE participants SET comprehension=? WHERE id=?", (json.dumps(attempts), pid))
            return len(attempts)

    def withdraw(self, pid: str, reason: str, *, replace: bool = True) -> str | None:
        """Delete a participant's answers, platform ids and link; keep a tombstone (id, time, reason).

        ``replace`` (a slot of the study's own links, not an imported participant): the slot's design (its
        condition, team, world order and tasks) is dealt again as a new, unclaimed slot ``<id>-r<n>`` with a
        fresh token, so that the join link can give it to someone new and the conditions stay balanced.
        Returns the new slot's id, or None.
        """
        with self.transaction() as db:
            known = db.execute("SELECT * FROM participants WHERE id=? AND id NOT IN "
                               "(SELECT participant FROM withdrawals)", (pid,)).fetchone()
            if known is None:
                raise InputError(f"no participant {pid!r} in this study (or already withdrawn)", self.folder)
            new_id = self._replacement(db, known) if replace and known["source"] == "link" else None
            db.execute("DELETE FROM tasks WHERE participant=?", (pid,))
            db.execute("UPDATE participants SET token=NULL, platform_pid=NULL, platform=NULL, consent=NULL, "
                       "consent_at=NULL, comprehension=NULL, claimed_at=COALESCE(claimed_at, ?) WHERE id=?",
                       (self.clock(), pid))
            db.execute("INSERT INTO withdrawals VALUES (?, ?, ?)", (pid, self.clock(), reason))
            return new_id

    @staticmethod
    def _replacement(db: sqlite3.Connection, slot: sqlite3.Row) -> str:
        """A new unclaimed slot with ``slot``'s design and unanswered copies of its tasks; its id."""
        root = str(slot["id"]).split("-r")[0]
        taken = {r[0] for r in db.execute("SELECT id FROM participants WHERE id LIKE ?", (f"{root}-r%",))}
        new_id = next(f"{root}-r{n}" for n in range(1, len(taken) + 2) if f"{root}-r{n}" not in taken)
        db.execute("INSERT INTO participants (id, token, condition, team, world_order, source, position) "
                   "VALUES (?, ?, ?, ?, ?, 'link', ?)",
                   (new_id, new_token(), slot["condition"], slot["team"], slot["world_order"], slot["position"]))
        db.execute("INSERT INTO tasks (participant, position, world, agent, team, practice, attention) "
                   "SELECT ?, position, world, agent, team, practice, attention FROM tasks WHERE participant=? "
                   "ORDER BY position", (new_id, slot["id"]))
        return new_id

    # ---------------------------------------------------------------- tasks
    def tasks(self, *, participant: str | None = None, scored_only: bool = False,
              attention: bool = False) -> list[Task]:
        """Task rows by participant and position; ``scored_only`` drops practice (and, unless
        ``attention``, attention-check) tasks."""
        sql = "SELECT * FROM tasks"
        cond, args = [], []
        if participant is not None:
            cond.append("participant=?")
            args.append(participant)
        if scored_only:
            cond.append("practice=0" if attention else "practice=0 AND attention=0")
        if cond:
            sql += " WHERE " + " AND ".join(cond)
        return [Task.from_row(r) for r in self._all(sql + " ORDER BY participant, position", tuple(args))]

    def task(self, task_id: int) -> Task | None:
        rows = self._all("SELECT * FROM tasks WHERE id=?", (task_id,))
        return Task.from_row(rows[0]) if rows else None

    def current_task(self, participant: str, *, show: bool = True) -> Task | None:
        """The participant's first unanswered task (None when done); ``show`` stamps its shown time."""
        with self.lock:
            rows = self._all("SELECT * FROM tasks WHERE participant=? AND answer IS NULL ORDER BY position LIMIT 1",
                             (participant,))
            if not rows:
                return None
            task = Task.from_row(rows[0])
            if show and task.shown_at is None:
                with self.transaction() as db:
                    db.execute("UPDATE tasks SET shown_at=? WHERE id=? AND shown_at IS NULL", (self.clock(), task.id))
                task = self.task(task.id) or task
            return task

    def counts(self, participant: str) -> tuple[int, int]:
        """(answered, total) non-practice tasks of a participant."""
        rows = self._all("SELECT COUNT(answer) AS a, COUNT(*) AS n FROM tasks WHERE participant=? AND practice=0",
                         (participant,))
        return int(rows[0]["a"]), int(rows[0]["n"])

    def store_answer(self, task_id: int, answer: Any, *, now: float | None = None, key: str | None = None,
                     client_ms: float | None = None, client_flag: str | None = None) -> str:
        """Store an answer in one transaction: ``"stored"``; ``"replayed"`` when the task already holds
        this answer under the same idempotency ``key`` (nothing changed); else ``"conflict"``."""
        t = self.clock() if now is None else now
        text = json.dumps(answer, separators=(",", ":"))
        with self.transaction() as db:
            cur = db.execute(
                "UPDATE tasks SET answer=?, answered_at=?, answer_key=?, client_ms=?, client_flag=?, "
                "seconds=CASE WHEN shown_at IS NULL THEN NULL ELSE MAX(0, ? - shown_at) END "
                "WHERE id=? AND answer IS NULL",
                (text, t, key, client_ms, client_flag, t, task_id))
            if cur.rowcount == 1:
                return "stored"
            row = db.execute("SELECT answer, answer_key FROM tasks WHERE id=?", (task_id,)).fetchone()
        if key is not None and row is not None and row["answer_key"] == key and row["answer"] == text:
            return "replayed"
        return "conflict"

    def declared(self, team: str, world: str, *, exclude_agent: int | None) -> dict[int, str]:
        """Agent -> first choice of the answered agent tasks of (team, world)."""
        out: dict[int, str] = {}
        for r in self._all("SELECT agent, answer FROM tasks WHERE team=? AND world=? AND answer IS NOT NULL "
                           "AND agent IS NOT NULL AND attention=0", (team, world)):
            if int(r["agent"]) != exclude_agent:
                ranking = json.loads(r["answer"]).get("ranking") or []
                if ranking:
                    out[int(r["agent"])] = str(ranking[0])
        return dict(sorted(out.items()))
