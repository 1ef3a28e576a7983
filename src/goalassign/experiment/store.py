"""The results store: one SQLite file (``results.sqlite``) per experiment folder.

Tables
    ``runs``        one row per ``goalassign run`` invocation: package version, git commit,
                    experiment file and its hash, Python, platform, start/end, status.
    ``worlds``      world id -> number of agents, size, content hash and the scenario JSON.
    ``strategies``  name -> fingerprint, options JSON, the model actually used, notes.
    ``episodes``    one row per (world, strategy, trial): EpisodeRecord fields as columns,
                    arrivals / finished_on / paths / steps / stats as JSON.
    ``calls``       one row per LLM call of an episode.

An episode and its calls are written in one transaction, so a finished episode
is either entirely there or not at all. The database runs in WAL mode with
``synchronous=NORMAL``: a killed process (even ``kill -9``) loses at most the
episodes that had not been committed. Only the driver process writes.

Faults
    The file carries SQLite's ``application_id`` (:data:`APPLICATION_ID`) and
    ``user_version`` (:data:`SCHEMA_VERSION`). An existing store is always opened
    read-only first and checked (:func:`check_store`): its identity, SQLite's
    ``PRAGMA quick_check``, the tables and columns of :data:`SCHEMA` (stores made
    before the id existed are recognised by their tables and columns) and every
    stored value against its meaning (a makespan is a whole number, options a JSON
    object, an episode's world and strategy are in their tables, ...). Only once
    every check passes is it opened for writing, and bringing a current store up to
    date writes nothing. Any other SQLite file, a garbage, damaged or meaningless
    file, and a non-empty file without tables, is refused in one line
    (:class:`InputError`) and never written to; only a missing or 0-byte file is a
    new store. ``report``/``replay``/``export`` open the store read-only (``mode=ro``).
    A write that fails (disk full, read-only file system, locked) raises a one-line
    :class:`StoreError`; the run is then recorded as ``failed``, never ``finished``,
    and the same command resumes it. Each run stores its process id and host; a run
    still ``running`` whose process is gone is marked ``interrupted`` when the store
    is next opened for writing (and reported so by read-only opens).
    URLs are masked (:func:`goalassign.redact.mask_text`) in everything stored.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import hashlib
import json
import os
import platform
import socket
import sqlite3
import subprocess
import sys
import time
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from ..db import connect
from ..errors import InputError
from ..fileio import clip, write_error
from ..records import CALL_COLUMNS, EpisodeRecord, TaskPoolStats
from ..redact import mask_data, mask_text

STORE_NAME = "results.sqlite"
#: ``PRAGMA user_version`` of stores this code writes (2: runs.pid and runs.host).
SCHEMA_VERSION = 2
#: ``PRAGMA application_id`` of a goalassign results store (the bytes "GoAs").
APPLICATION_ID = int.from_bytes(b"GoAs", "big")
#: Bytes set aside (a hidden file beside the store) while a run writes, freed when the disk fills
#: up so that the run can still be recorded as failed.
RESERVE_BYTES = 256 * 1024
#: Tables every goalassign store has (how a store from before APPLICATION_ID is recognised).
STORE_TABLES = frozenset({"meta", "runs", "worlds", "strategies", "episodes", "calls"})


class StoreError(InputError):
    """The results store cannot be written (disk full, read-only, locked) or read (damaged)."""

SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT);
CREATE TABLE IF NOT EXISTS runs (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    started TEXT NOT NULL, ended TEXT, status TEXT NOT NULL,
    package_version TEXT, git_commit TEXT, experiment_file TEXT, experiment_hash TEXT,
    experiment TEXT, python TEXT, platform TEXT, argv TEXT, executor TEXT, workers INTEGER,
    full INTEGER, episodes_written INTEGER DEFAULT 0, notes TEXT, pid INTEGER, host TEXT
);
CREATE TABLE IF NOT EXISTS worlds (
    world TEXT PRIMARY KEY, position INTEGER, agents INTEGER, size INTEGER,
    hash TEXT NOT NULL, scenario TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS strategies (
    name TEXT PRIMARY KEY, fingerprint TEXT NOT NULL, policy TEXT, options TEXT NOT NULL,
    configured TEXT, model_used TEXT, fallback INTEGER DEFAULT 0, note TEXT,
    position INTEGER, world_limit INTEGER, skipped INTEGER DEFAULT 0
);
CREATE TABLE IF NOT EXISTS episodes (
    world TEXT NOT NULL, strategy TEXT NOT NULL, trial INTEGER NOT NULL,
    seed INTEGER, agents INTEGER, execution TEXT, ranking TEXT,
    makespan INTEGER, failed INTEGER, collisions INTEGER,
    static_makespan INTEGER, optimal_makespan INTEGER, sum_of_costs INTEGER,
    calls INTEGER, prompt_tokens INTEGER, completion_tokens INTEGER, cost_usd REAL,
    error TEXT, wall_s REAL, run_id INTEGER, finished_at TEXT,
    initial_targets TEXT, arrivals TEXT, finished_on TEXT, paths TEXT, steps TEXT, stats TEXT,
    PRIMARY KEY (world, strategy, trial)
);
CREATE TABLE IF NOT EXISTS calls (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    world TEXT NOT NULL, strategy TEXT NOT NULL, trial INTEGER NOT NULL, seq INTEGER NOT NULL,
    t INTEGER, agent INTEGER, model TEXT, status TEXT, cached INTEGER,
    prompt_tokens INTEGER, completion_tokens INTEGER, cost_usd REAL, latency_s REAL,
    record TEXT
);
CREATE INDEX IF NOT EXISTS calls_episode ON calls (world, strategy, trial);
CREATE TABLE IF NOT EXISTS errors (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    world TEXT NOT NULL, strategy TEXT NOT NULL, trial INTEGER NOT NULL, run_id INTEGER, at TEXT,
    error TEXT
);
"""

EPISODE_COLUMNS = (
    "world", "strategy", "trial", "seed", "agents", "execution", "ranking", "makespan", "failed",
    "collisions", "static_makespan", "optimal_makespan", "sum_of_costs", "calls", "prompt_tokens",
    "completion_tokens", "cost_usd", "error", "wall_s", "run_id", "finished_at",
    "initial_targets", "arrivals", "finished_on", "paths", "steps", "stats",
)
JSON_COLUMNS = ("initial_targets", "arrivals", "finished_on", "paths", "steps", "stats")


def _now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())


def git_commit() -> str | None:
    """The commit of the source checkout goalassign runs from, if it is one."""
    here = Path(__file__).resolve().parent
    try:
        out = subprocess.run(["git", "-C", str(here), "rev-parse", "HEAD"], capture_output=True,
                             text=True, timeout=5, check=False)
    except (OSError, subprocess.SubprocessError):
        return None
    if out.returncode != 0:
        return None
    commit = out.stdout.strip()
    dirty = subprocess.run(["git", "-C", str(here), "status", "--porcelain", "--untracked-files=no"],
                           capture_output=True, text=True, timeout=5, check=False)
    return commit + ("+dirty" if dirty.returncode == 0 and dirty.stdout.strip() else "")


def scenario_hash(data: dict[str, Any]) -> str:
    core = {k: data[k] for k in ("size", "agents", "goals", "obstacles", "obstacle_rects") if k in data}
    blob = json.dumps(core, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def _int(v: Any) -> int | None:
    return None if v is None else int(v)


def _float(v: Any) -> float | None:
    return None if v is None else float(v)


def _alive(pid: int) -> bool:
    """Whether process ``pid`` exists on this host (always assumed on Windows, where
    ``os.kill(pid, 0)`` would terminate it)."""
    if os.name == "nt":
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OSError):
        return True  # exists, owned by someone else (or we cannot tell)
    return True


def _read_only_fs(path: Path) -> bool:
    try:
        return bool(os.statvfs(path.parent).f_flag & os.ST_RDONLY)
    except (OSError, AttributeError):
        return False


def _why(exc: sqlite3.Error) -> str:
    """A short reason for an SQLite failure."""
    msg = str(exc).lower()
    if "full" in msg:
        return "no space left on the device"
    if "readonly" in msg or "read-only" in msg:
        return "read-only file system or file"
    if "locked" in msg or "busy" in msg:
        return "locked by another process for too long"
    if "not a database" in msg or "malformed" in msg or "corrupt" in msg:
        return "the file is damaged or not an SQLite database"
    if "unable to open" in msg:
        return "cannot open the file (missing folder or no permission)"
    return " ".join(str(exc).split())[:80] or type(exc).__name__


def store_path(path: str | Path) -> Path:
    """The store file of ``path``: the file itself (``.sqlite``, ``.db``, ``.sqlite3``) or a folder's
    ``results.sqlite`` (even a folder named like runs/v1.5)."""
    p = Path(path)
    if p.is_dir() or p.suffix.lower() not in (".sqlite", ".db", ".sqlite3"):
        p = p / STORE_NAME
    return p


def _size(path: Path) -> int:
    try:
        return path.stat().st_size
    except OSError:
        return 0


def _stamp(path: Path) -> tuple[tuple[int, int], ...]:
    """(size, mtime in ns) of the store file and of its -wal: what tells that a checked store changed."""
    out = []
    for p in (path, path.with_name(path.name + "-wal")):
        try:
            st = p.stat()
            out.append((st.st_size, st.st_mtime_ns))
        except OSError:
            out.append((-1, -1))
    return tuple(out)


#: Stores that passed :func:`check_store` in this process: resolved path -> their :func:`_stamp` then.
_PASSED: dict[Path, tuple[tuple[int, int], ...]] = {}

#: Tables a store may lack (made before they existed; the next writable open creates them).
OPTIONAL_TABLES = frozenset({"errors"})
#: Columns a store may lack, as (table, column) (schema 1; the next writable open adds them).
OPTIONAL_COLUMNS = frozenset({("runs", "pid"), ("runs", "host")})


@functools.cache
def expected_columns() -> dict[str, dict[str, str]]:
    """table -> column -> declared type, of :data:`SCHEMA` (read from SQLite itself, not parsed here)."""
    con = sqlite3.connect(":memory:")
    try:
        con.executescript(SCHEMA)
        tables = [r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type='table' "
                                            "AND name NOT LIKE 'sqlite_%'")]
        return {t: {r[1]: r[2] for r in con.execute(f"PRAGMA table_info({t})")} for t in tables}
    finally:
        con.close()


def _schema_problem(con: sqlite3.Connection) -> str | None:
    """What in the store's tables and columns differs from :data:`SCHEMA` (older stores allowed), or None."""
    have = {r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type='table'")}
    for table, columns in expected_columns().items():
        if table not in have:
            if table in OPTIONAL_TABLES:
                continue
            return f"no table {table!r}"
        found = {r[1]: r[2] for r in con.execute(f"PRAGMA table_info({table})")}
        for col, kind in columns.items():
            if col not in found:
                if (table, col) in OPTIONAL_COLUMNS:
                    continue
                return f"table {table!r} has no column {col!r}"
            if found[col].upper() != kind.upper():
                return f"column {table}.{col} is {found[col] or 'untyped'}, not {kind}"
    return None


# What a stored value must be, as SQL that is true for a bad value ({c}: the column).
_COUNT = ("typeof({c}) != 'integer' OR {c} < 0", "is not a whole number >= 0")
_OPT_COUNT = ("{c} IS NOT NULL AND (typeof({c}) != 'integer' OR {c} < 0)", "is not a whole number >= 0")
_POSITIVE = ("typeof({c}) != 'integer' OR {c} < 1", "is not a whole number >= 1")
_OPT_POSITIVE = ("{c} IS NOT NULL AND (typeof({c}) != 'integer' OR {c} < 1)", "is not a whole number >= 1")
_OPT_INT = ("{c} IS NOT NULL AND typeof({c}) != 'integer'", "is not a whole number")
_OPT_AMOUNT = ("{c} IS NOT NULL AND (typeof({c}) NOT IN ('integer', 'real') OR {c} < 0)", "is not a number >= 0")
_FLAG = ("typeof({c}) != 'integer' OR {c} NOT IN (0, 1)", "is not 0 or 1")
_OPT_FLAG = ("{c} IS NOT NULL AND (typeof({c}) != 'integer' OR {c} NOT IN (0, 1))", "is not 0 or 1")
_TEXT = ("typeof({c}) != 'text'", "is not text")
_OPT_TEXT = ("{c} IS NOT NULL AND typeof({c}) != 'text'", "is not text")


#: A JSON column's text as SQLite's JSON functions read it: Python's json writes NaN and Infinity, which
#: RFC 8259 (and json_valid) does not have; the numbers they stand for do not change a value's shape.
_LAX = "replace(replace({c}, 'NaN', '0'), 'Infinity', '0')"


def _json_shape(test: str) -> str:
    """SQL true for a JSON column ({c}) whose text is not JSON, or whose JSON fails ``test`` (SQL over ``{j}``,
    the JSON text); NaN and Infinity (:data:`_LAX`) are read as numbers, only where the strict text fails."""
    return (f"CASE WHEN json_valid({{c}}) THEN {test.replace('{j}', '{c}')} "
            f"WHEN json_valid({_LAX}) THEN {test.replace('{j}', _LAX)} ELSE 1 END")


def _json(kind: str, *, empty: bool = False) -> tuple[str, str]:
    """A JSON column holding a JSON ``kind`` (object, array) or NULL (or '' with ``empty``)."""
    blank = " AND {c} != ''" if empty else ""
    return f"{{c}} IS NOT NULL{blank} AND " + _json_shape(f"json_type({{j}}) != '{kind}'"), f"is not a JSON {kind}"


#: Counters of an episode's stats that the report adds up and averages: numbers (or null) when present.
NUMERIC_STATS = ("calls", "cache_hits", "prompt_tokens", "completion_tokens", "cost_usd", "messages",
                 "message_tokens", "invalid_moves", "nav_calls", "events", "goals_served", "goals_total",
                 "throughput_100", "service_mean", "service_max",
                 *TaskPoolStats.keys())  # a lifelong task pool's (every one a number)
_STATS = ("{c} IS NOT NULL AND " + _json_shape(
    "json_type({j}) != 'object' OR EXISTS (SELECT 1 FROM json_each({j}) WHERE key IN ("
    + ", ".join(f"'{k}'" for k in NUMERIC_STATS) + ") AND type NOT IN ('integer', 'real', 'null'))"),
    "is not a JSON object of numeric counters")
_EXPERIMENT = ("{c} IS NOT NULL AND " + _json_shape(
    "json_type({j}) != 'object' OR json_type({j}, '$.title') NOT IN ('text', 'null') "
    "OR json_type({j}, '$.description') NOT IN ('text', 'null')"),
    "is not an experiment (a JSON object, its title and description text)")

_SCENARIO = ("CASE WHEN json_valid(scenario) AND json_type(scenario) = 'object' THEN "
             "json_type(scenario, '$.size') IS NOT 'integer' OR json_extract(scenario, '$.size') < 1 "
             "OR json_extract(scenario, '$.size') != size OR json_type(scenario, '$.agents') IS NOT 'array' "
             "OR json_array_length(scenario, '$.agents') != agents OR json_type(scenario, '$.goals') IS NOT 'array' "
             "ELSE 1 END", "is not a scenario of that size and number of agents")

#: table -> (its key columns, {column: check}); a check is skipped where an older store lacks the column.
VALUE_CHECKS: dict[str, tuple[tuple[str, ...], dict[str, tuple[str, str]]]] = {
    "runs": (("id",), {"id": _POSITIVE, "started": _TEXT, "status": _TEXT, "experiment": _EXPERIMENT,
                       "argv": _json("array"), "notes": _json("array"), "workers": _OPT_COUNT, "full": _OPT_FLAG,
                       "episodes_written": _OPT_COUNT, "pid": _OPT_INT, "host": _OPT_TEXT}),
    "worlds": (("world",), {"world": _TEXT, "position": _OPT_COUNT, "agents": _POSITIVE, "size": _POSITIVE,
                            "hash": _TEXT, "scenario": _SCENARIO}),
    "strategies": (("name",), {"name": _TEXT, "fingerprint": _TEXT, "policy": _OPT_TEXT,
                               "options": (_json("object")[0] + " OR options IS NULL", "is not a JSON object"),
                               "configured": _json("object", empty=True), "model_used": _OPT_TEXT,
                               "fallback": _OPT_FLAG, "note": _OPT_TEXT, "position": _OPT_COUNT,
                               "world_limit": _OPT_POSITIVE, "skipped": _OPT_FLAG}),
    "episodes": (("world", "strategy", "trial"), {
        "world": ("world NOT IN (SELECT world FROM worlds)", "is not in the worlds table"),
        "strategy": ("strategy NOT IN (SELECT name FROM strategies)", "is not in the strategies table"),
        "trial": _COUNT, "seed": _OPT_INT, "agents": _POSITIVE, "execution": _TEXT, "ranking": _TEXT,
        "makespan": _COUNT, "failed": _FLAG, "collisions": _COUNT, "static_makespan": _OPT_COUNT,
        "optimal_makespan": _OPT_COUNT, "sum_of_costs": _OPT_COUNT, "calls": _OPT_COUNT,
        "prompt_tokens": _OPT_COUNT, "completion_tokens": _OPT_COUNT, "cost_usd": _OPT_AMOUNT,
        "error": _OPT_TEXT, "wall_s": _OPT_AMOUNT, "run_id": _OPT_INT, "initial_targets": _json("array"),
        "arrivals": _json("array"), "finished_on": _json("array"), "stats": _STATS}),
    # paths and steps (the bulk of a store) are checked as they are read (Store._json): replay only
    "calls": (("id",), {"world": _TEXT, "strategy": _TEXT, "trial": _COUNT, "seq": _COUNT, "t": _OPT_INT,
                        "agent": _OPT_INT, "model": _OPT_TEXT, "status": _OPT_TEXT, "cached": _OPT_FLAG,
                        "prompt_tokens": _OPT_COUNT, "completion_tokens": _OPT_COUNT, "cost_usd": _OPT_AMOUNT,
                        "latency_s": _OPT_AMOUNT, "record": _json("object")}),
    "errors": (("id",), {"world": _TEXT, "strategy": _TEXT, "trial": _COUNT, "error": _OPT_TEXT}),
}


def _show(v: Any) -> str:
    """A stored key value as the error line shows it (short, one line)."""
    return mask_text(clip(" ".join(str(v).split()), 40))


def _value_problem(con: sqlite3.Connection, table: str) -> str | None:
    """The first row of ``table`` whose value breaks the schema's meaning, said in words, or None."""
    keys, checks = VALUE_CHECKS[table]
    have = {r[1] for r in con.execute(f"PRAGMA table_info({table})")}
    live = [(col, check) for col, check in checks.items() if col in have]
    if not live:
        return None
    cases = " ".join(f"WHEN {sql.format(c=col)} THEN {i}" for i, (col, (sql, _)) in enumerate(live))
    row = con.execute(f"SELECT {', '.join(keys)}, CASE {cases} END AS bad FROM {table} "
                      f"WHERE bad IS NOT NULL LIMIT 1").fetchone()
    if row is None:
        return None
    col, (_, what) = live[int(row[-1])]
    return f"{table} {'/'.join(_show(v) for v in row[:-1])}: {col} {what}"


def check_store(con: sqlite3.Connection) -> str | None:
    """Why the store behind ``con`` cannot be used, in words, or None: SQLite's ``quick_check``, then the
    tables and columns of :data:`SCHEMA` (older stores allowed), then every stored value against its meaning
    (types, ranges, JSON, episodes of known worlds and strategies). Reads only."""
    result = [r[0] for r in con.execute("PRAGMA quick_check(1)")]
    if result != ["ok"]:
        return f"the results store is damaged (SQLite's quick_check: {clip(' '.join(str(result[0]).split()), 80)})"
    problem = _schema_problem(con)
    if problem is not None:
        return f"not a goalassign results store ({problem})"
    have = {r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type='table'")}
    for table in VALUE_CHECKS:
        if table in have:
            problem = _value_problem(con, table)
            if problem is not None:
                return f"the results store is damaged ({problem})"
    problem = _strategy_problem(con)
    return None if problem is None else f"the results store is damaged ({problem})"


def _strategy_problem(con: sqlite3.Connection) -> str | None:
    """The first stored strategy whose options are not a strategy (as the report reads them: the keys
    :class:`~goalassign.spec.StrategySpec` knows), or None."""
    from pydantic import ValidationError

    from ..spec import StrategySpec

    for name, options in con.execute("SELECT name, options FROM strategies"):
        opts = json.loads(options)
        try:
            StrategySpec.model_validate({**{k: v for k, v in opts.items() if k in StrategySpec.model_fields},
                                         "name": name})
        except (ValidationError, InputError) as exc:
            if isinstance(exc, ValidationError):
                err = exc.errors()[0]
                why = ".".join(str(x) for x in err.get("loc", ())) + f" {err.get('msg', 'invalid')}"
            else:
                why = str(exc)
            return f"strategies {_show(name)}: options are not a strategy ({clip(' '.join(why.split()), 50)})"
    return None


class Store:
    """A results store (``OUTDIR/results.sqlite``).

    Every method raises :class:`StoreError` (one line) instead of an ``sqlite3`` error.
    """

    def __init__(self, path: str | Path, *, create: bool = True, readonly: bool = False) -> None:
        p = store_path(path)
        self.path = p
        self.readonly = readonly
        #: Why a write failed (then the run is recorded as failed), or None.
        self.failed: str | None = None
        if not p.exists():
            if not create or readonly:
                raise InputError("no results store here (run `goalassign run` first)", p.parent)
            try:
                p.parent.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise write_error(exc, p.parent) from None
        elif not p.is_file():
            raise StoreError("not a results store (not a regular file)", p)
        # An existing store is checked read-only (identity, quick_check, schema, values) before
        # anything can be written to it; only a 0-byte file, or none, is a new store.
        ro = self._open_checked() if readonly or _size(p) else None
        if readonly:
            assert ro is not None
            self.db = ro
        else:
            if ro is not None:
                ro.close()
            try:  # the identity again, in the transaction that brings the schema up to date
                self.db = connect(p, check_same_thread=False, check=self._check_identity, setup=self._initialise)
            except sqlite3.Error as exc:
                raise StoreError(f"cannot write the results store: {_why(exc)}", p) from None
        self.db.row_factory = sqlite3.Row

    def _open_checked(self) -> sqlite3.Connection:
        """A read-only connection to the store, after :meth:`_check_identity` and :func:`check_store`
        (not repeated in this process for a file, and its -wal, unchanged since it passed)."""
        try:
            con = connect(self.path, readonly=True, check_same_thread=False, check=self._check_identity)
        except sqlite3.Error as exc:
            raise StoreError(f"cannot open the results store: {self._why_open(exc)}", self.path) from None
        stamp = _stamp(self.path)
        if _PASSED.get(self.path.resolve()) == stamp:
            return con
        try:
            problem = check_store(con)
        except sqlite3.Error as exc:
            con.close()
            raise StoreError(f"cannot read the results store: {_why(exc)}", self.path) from None
        if problem is not None:
            con.close()
            raise StoreError(f"{problem}; goalassign leaves it as it is", self.path)
        _PASSED[self.path.resolve()] = stamp
        return con

    def _why_open(self, exc: sqlite3.Error) -> str:
        why = _why(exc)
        if not self.readonly and "damaged" not in why and _read_only_fs(self.path):
            return "read-only file system"
        return why

    def _check_identity(self, con: sqlite3.Connection) -> None:
        """Refuse (before anything is written) a file that is not a goalassign store."""
        try:
            app = int(con.execute("PRAGMA application_id").fetchone()[0])
            version = int(con.execute("PRAGMA user_version").fetchone()[0])
            tables = {r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type='table'")}
        except sqlite3.Error as exc:
            why = self._why_open(exc)
            if "damaged" in why:
                raise StoreError(f"not a goalassign results store ({why}); goalassign leaves it as it is",
                                 self.path) from None
            raise StoreError(f"cannot open the results store: {why}", self.path) from None
        if app == APPLICATION_ID:
            if version > SCHEMA_VERSION:
                raise StoreError(f"results store of a newer goalassign (schema {version}, this one reads "
                                 f"{SCHEMA_VERSION}); upgrade goalassign", self.path)
            return
        if app == 0 and tables >= STORE_TABLES:
            return  # a store written before the application id existed (its columns: check_store)
        if app == 0 and not tables and not self.readonly and not _size(self.path):
            return  # a new (0-byte) file: ours to initialise
        what = "an empty database" if app == 0 and not tables else "another program's SQLite database"
        raise StoreError(f"not a goalassign results store ({what}); goalassign leaves it as it is; "
                         "use another out folder", self.path)

    def _initialise(self, con: sqlite3.Connection) -> None:
        """Bring the schema up to date (in :func:`goalassign.db.connect`'s transaction); writes nothing
        to a store that is already current."""
        for statement in SCHEMA.split(";"):
            if statement.strip():
                con.execute(statement)  # IF NOT EXISTS: a no-op on a current store
        cols = {r[1] for r in con.execute("PRAGMA table_info(runs)")}
        for col, kind in (("pid", "INTEGER"), ("host", "TEXT")):
            if col not in cols:  # a schema-1 store
                con.execute(f"ALTER TABLE runs ADD COLUMN {col} {kind}")
        con.execute("INSERT OR IGNORE INTO meta VALUES ('schema_version', ?)", (str(SCHEMA_VERSION),))
        con.execute("UPDATE meta SET value=? WHERE key='schema_version' AND value IS NOT ?",
                    (str(SCHEMA_VERSION), str(SCHEMA_VERSION)))
        for pragma, value in (("application_id", APPLICATION_ID), ("user_version", SCHEMA_VERSION)):
            if int(con.execute(f"PRAGMA {pragma}").fetchone()[0]) != value:
                con.execute(f"PRAGMA {pragma}={value}")
        self._mark_interrupted(con)

    @staticmethod
    def _mark_interrupted(con: sqlite3.Connection) -> None:
        """Runs still 'running' whose process on this host is gone become 'interrupted'."""
        host = socket.gethostname()
        gone = [r[0] for r in con.execute("SELECT id, pid, host FROM runs WHERE status='running'")
                if r[1] is not None and r[2] == host and int(r[1]) != os.getpid() and not _alive(int(r[1]))]
        if gone:
            con.executemany("UPDATE runs SET status='interrupted', episodes_written="
                                "(SELECT COUNT(*) FROM episodes WHERE run_id=runs.id) WHERE id=?",
                                [(i,) for i in gone])

    @property
    def _reserve(self) -> Path:
        return self.path.with_name(f".{self.path.name}.reserve")

    def _fault(self, exc: sqlite3.Error, writing: bool = True) -> StoreError:
        why = _why(exc)
        if writing:
            self.failed = why
            with contextlib.suppress(OSError):
                self._reserve.unlink(missing_ok=True)  # room for end_run's one-row update
            return StoreError(f"cannot write the results store: {why}; finished episodes are kept, "
                              "the same command resumes once this is fixed", self.path)
        return StoreError(f"cannot read the results store: {why}", self.path)

    def _query(self, sql: str, args: Any = ()) -> list[sqlite3.Row]:
        """All rows of a read query (an SQLite error becomes a :class:`StoreError`)."""
        try:
            return self.db.execute(sql, args).fetchall()
        except sqlite3.Error as exc:
            raise self._fault(exc, writing=False) from None

    def close(self) -> None:
        with contextlib.suppress(sqlite3.Error):
            self.db.close()

    def __enter__(self) -> Store:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @contextmanager
    def transaction(self) -> Iterator[sqlite3.Connection]:
        """One write transaction; ``IntegrityError`` passes through, other SQLite errors become
        a :class:`StoreError` (and mark the store as failed)."""
        try:
            self.db.execute("BEGIN IMMEDIATE")
        except sqlite3.Error as exc:
            raise self._fault(exc) from None
        try:
            yield self.db
        except BaseException as exc:
            with contextlib.suppress(sqlite3.Error):
                self.db.execute("ROLLBACK")
            if isinstance(exc, sqlite3.Error) and not isinstance(exc, sqlite3.IntegrityError):
                raise self._fault(exc) from None
            raise
        try:
            self.db.execute("COMMIT")
        except sqlite3.Error as exc:
            with contextlib.suppress(sqlite3.Error):
                self.db.execute("ROLLBACK")
            raise self._fault(exc) from None

    # ---------------------------------------------------------------- runs
    def start_run(self, *, experiment_file: str | None, experiment_hash: str, experiment_json: str,
                  argv: list[str], executor: str, workers: int, full: bool, notes: list[str]) -> int:
        from ..version import __version__

        with contextlib.suppress(OSError):
            self._reserve.write_bytes(bytes(RESERVE_BYTES))
        with self.transaction() as db:
            cur = db.execute(
                "INSERT INTO runs (started, status, package_version, git_commit, experiment_file, "
                "experiment_hash, experiment, python, platform, argv, executor, workers, full, notes, pid, host) "
                "VALUES (?, 'running', ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (_now(), __version__, git_commit(), experiment_file, experiment_hash, mask_text(experiment_json),
                 sys.version.split()[0], platform.platform(), json.dumps(mask_data(list(argv))), executor, workers,
                 int(full), json.dumps(mask_data(list(notes))), os.getpid(), socket.gethostname()),
            )
            return int(cur.lastrowid or 0)

    def end_run(self, run_id: int, status: str) -> None:
        """Close a run; its episode count is read from the store (exact even after an interrupt).

        After a failed write the run is recorded as ``failed`` whatever ``status`` says, and a
        second failure here is not raised again (the first one is what the user sees; a run
        left ``running`` is marked ``interrupted`` by the next open).
        """
        failed = self.failed
        try:
            with self.transaction() as db:
                db.execute("UPDATE runs SET ended=?, status=?, episodes_written="
                           "(SELECT COUNT(*) FROM episodes WHERE run_id=?) WHERE id=?",
                           (_now(), "failed" if failed else status, run_id, run_id))
        except StoreError:
            if failed is None:
                raise
        finally:
            with contextlib.suppress(OSError):
                self._reserve.unlink(missing_ok=True)

    def runs(self) -> list[dict[str, Any]]:
        """Every run; one still 'running' whose process on this host is gone reads 'interrupted'."""
        out = [dict(r) for r in self._query("SELECT * FROM runs ORDER BY id")]
        host = socket.gethostname()
        for r in out:
            pid = r.get("pid")
            if r["status"] == "running" and pid is not None and r.get("host") == host \
                    and int(pid) != os.getpid() and not _alive(int(pid)):
                r["status"] = "interrupted"
        return out

    def stored(self, keys: Iterable[tuple[str, str, int]]) -> int:
        """How many of the (world, strategy, trial) episodes are in the store now (by any run)."""
        done = self.done_keys()
        return sum(1 for k in keys if k in done)

    # ---------------------------------------------------------------- worlds
    def check_worlds(self, worlds: Iterable[tuple[str, dict[str, Any]]]) -> None:
        """:class:`InputError` if a world id of ``worlds`` is in the store with other contents (reads only)."""
        known = {r["world"]: r["hash"] for r in self._query("SELECT world, hash FROM worlds")}
        for wid, data in worlds:
            if wid in known and known[wid] != scenario_hash(data):
                raise InputError(f"world {wid!r} in this store is a different world (other preset, seed or file); "
                                 "use a new out folder", self.path.parent)

    def register_worlds(self, worlds: Iterable[tuple[str, dict[str, Any]]]) -> None:
        """Record the worlds; a known id with different contents is refused.

        The check and the insert are one transaction, so two runs starting together on
        one store both succeed (the second finds the first one's worlds).
        """
        items = [(wid, pos, data, scenario_hash(data)) for pos, (wid, data) in enumerate(worlds)]
        known = {r["world"]: r["hash"] for r in self._query("SELECT world, hash FROM worlds")}
        rows = {wid: (wid, pos, len(data["agents"]), int(data["size"]), h, mask_text(json.dumps(data, default=str)))
                for wid, pos, data, h in items if wid not in known}  # prepared outside the write lock
        with self.transaction() as db:
            known = {r[0]: r[1] for r in db.execute("SELECT world, hash FROM worlds")}
            new = []
            for wid, _pos, _data, h in items:
                if wid in known:
                    if known[wid] != h:
                        raise InputError(
                            f"world {wid!r} in this store is a different world (other preset, seed or file); "
                            "use a new out folder", self.path.parent)
                    continue
                new.append(rows[wid])
            if new:
                db.executemany("INSERT INTO worlds VALUES (?, ?, ?, ?, ?, ?)", new)

    def world(self, wid: str) -> dict[str, Any] | None:
        rows = self._query("SELECT scenario FROM worlds WHERE world=?", (wid,))
        return None if not rows else self._json(rows[0]["scenario"])

    def worlds(self) -> list[dict[str, Any]]:
        return [dict(r) for r in self._query(
            "SELECT world, position, agents, size, hash FROM worlds ORDER BY position, world")]

    # ---------------------------------------------------------------- strategies
    def check_strategy(self, name: str, fingerprint: str, options: dict[str, Any]) -> None:
        """Raise :class:`InputError` if ``name`` has stored episodes made with other options."""
        rows = self._query("SELECT fingerprint, options FROM strategies WHERE name=?", (name,))
        row = rows[0] if rows else None
        if row is not None and row["fingerprint"] != fingerprint:
            n = self._query("SELECT COUNT(*) FROM episodes WHERE strategy=?", (name,))[0][0]
            if n:
                old = self._json(row["options"])
                options = mask_data(options)
                diff = sorted(k for k in set(old) | set(options) if old.get(k) != options.get(k))
                raise InputError(
                    f"strategy {name!r} has other options ({', '.join(diff)}) than the {n} episodes already "
                    f"stored under that name; rename it or use a new out folder", self.path.parent)

    def register_strategy(self, *, name: str, fingerprint: str, policy: str, options: dict[str, Any],
                          configured: dict[str, Any], model_used: str, fallback: bool, note: str,
                          position: int, world_limit: int | None, skipped: bool) -> None:
        """Record a strategy; the same name with other options (fingerprint) is refused."""
        self.check_strategy(name, fingerprint, options)
        with self.transaction() as db:
            db.execute(
                "INSERT INTO strategies VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?) ON CONFLICT(name) DO UPDATE SET "
                "fingerprint=excluded.fingerprint, policy=excluded.policy, options=excluded.options, "
                "configured=excluded.configured, model_used=excluded.model_used, fallback=excluded.fallback, "
                "note=excluded.note, position=excluded.position, world_limit=excluded.world_limit, "
                "skipped=excluded.skipped",
                (name, fingerprint, policy, json.dumps(mask_data(options), sort_keys=True),
                 json.dumps(mask_data(configured), sort_keys=True), mask_text(model_used), int(fallback),
                 mask_text(note), position, world_limit, int(skipped)),
            )

    def strategies(self) -> list[dict[str, Any]]:
        out = []
        for r in self._query("SELECT * FROM strategies ORDER BY position, name"):
            d = dict(r)
            d["options"] = self._json(d["options"])
            d["configured"] = self._json(d["configured"]) if d["configured"] else {}
            out.append(d)
        return out

    # ---------------------------------------------------------------- episodes
    def done_keys(self) -> dict[tuple[str, str, int], int | None]:
        """(world, strategy, trial) -> seed of every finished episode."""
        return {(r[0], r[1], int(r[2])): r[3] for r in
                self._query("SELECT world, strategy, trial, seed FROM episodes")}

    def add_episode(self, rec: EpisodeRecord, *, run_id: int) -> bool:
        """Commit one finished episode (its record carries its trial, seed and wall time) and its LLM calls
        atomically; False if it was already there."""
        flat = rec.to_row()
        row = {
            **{c: flat[c] for c in EPISODE_COLUMNS if c in flat},
            "seed": rec.seed, "failed": int(rec.failed),
            "calls": _int(flat.get("calls")), "prompt_tokens": _int(flat.get("prompt_tokens")),
            "completion_tokens": _int(flat.get("completion_tokens")), "cost_usd": _float(flat.get("cost_usd")),
            "error": None if rec.error is None else mask_text(rec.error), "wall_s": rec.wall_s, "run_id": run_id,
            "finished_at": _now(), "initial_targets": rec.initial_targets, "arrivals": rec.arrivals,
            "finished_on": rec.finished_on, "paths": rec.paths, "steps": [s.to_row() for s in rec.steps],
            "stats": rec.stats.to_dict(),
        }
        values = [mask_text(json.dumps(row[c], default=str)) if c in JSON_COLUMNS else row[c]
                  for c in EPISODE_COLUMNS]
        calls = []
        for call in rec.call_records():
            if call.cost_usd is None:
                call = dataclasses.replace(call, cost_usd=self._call_cost(
                    dict(call.record), call.prompt_tokens, call.completion_tokens))
            crow = call.to_row()
            crow["record"] = mask_text(crow["record"])
            calls.append(tuple(crow[c] for c in CALL_COLUMNS))
        try:
            with self.transaction() as db:
                db.execute(f"INSERT INTO episodes ({', '.join(EPISODE_COLUMNS)}) VALUES "
                           f"({', '.join('?' * len(EPISODE_COLUMNS))})", values)
                db.executemany(f"INSERT INTO calls ({', '.join(CALL_COLUMNS)}) "
                               f"VALUES ({', '.join('?' * len(CALL_COLUMNS))})", calls)
        except sqlite3.IntegrityError:
            return False
        return True

    def episodes(self, *, strategy: str | None = None, world: str | None = None,
                 heavy: bool = False) -> list[EpisodeRecord]:
        """The stored episodes, in (world, strategy, trial) order, each the
        :class:`~goalassign.records.EpisodeRecord` that was added (with its ``run_id`` and
        ``finished_at``; its calls are in :meth:`calls`). Without ``heavy`` their ``paths`` and
        ``steps`` are left empty (not read)."""
        cols = [c for c in EPISODE_COLUMNS if heavy or c not in ("paths", "steps")]
        sql = f"SELECT {', '.join(cols)} FROM episodes"
        where, args = [], []
        if strategy is not None:
            where.append("strategy=?")
            args.append(strategy)
        if world is not None:
            where.append("world=?")
            args.append(world)
        if where:
            sql += " WHERE " + " AND ".join(where)
        sql += " ORDER BY world, strategy, trial"
        out = []
        for r in self._query(sql, args):
            d = dict(r)
            for c in JSON_COLUMNS:
                if c in d and d[c] is not None:
                    d[c] = self._json(d[c])
            try:
                out.append(EpisodeRecord.from_row(d))
            except (TypeError, ValueError, KeyError) as exc:
                raise StoreError(f"the results store is damaged (an episode row does not read: {exc})",
                                 self.path) from None
        return out

    def calls(self) -> list[dict[str, Any]]:
        return [dict(r) for r in self._query("SELECT * FROM calls ORDER BY world, strategy, trial, seq")]

    # ---------------------------------------------------------------- episode errors
    def add_error(self, *, world: str, strategy: str, trial: int, run_id: int, error: str) -> None:
        """Record an episode that ended in an error (e.g. a model request that kept failing).

        It is not a result: the episode stays pending, and a rerun retries it.
        """
        with self.transaction() as db:
            db.execute("INSERT INTO errors (world, strategy, trial, run_id, at, error) VALUES (?, ?, ?, ?, ?, ?)",
                       (world, strategy, trial, run_id, _now(), mask_text(error)))

    def errors(self, *, pending: bool = True) -> list[dict[str, Any]]:
        """Episode errors, oldest first; ``pending``: only episodes still without a result."""
        tables = {r[0] for r in self._query("SELECT name FROM sqlite_master WHERE type='table'")}
        if "errors" not in tables:  # a store from before the table existed, opened read-only
            return []
        sql = "SELECT * FROM errors"
        if pending:
            sql += (" WHERE NOT EXISTS (SELECT 1 FROM episodes e WHERE e.world=errors.world AND "
                    "e.strategy=errors.strategy AND e.trial=errors.trial)")
        return [dict(r) for r in self._query(sql + " ORDER BY id")]

    def count(self, table: str = "episodes") -> int:
        assert table in ("episodes", "calls", "worlds", "strategies", "runs")
        return int(self._query(f"SELECT COUNT(*) FROM {table}")[0][0])

    # ---------------------------------------------------------------- helpers
    def _json(self, text: str) -> Any:
        try:
            return json.loads(text)
        except ValueError:
            raise StoreError("the results store is damaged (a stored value is not JSON)", self.path) from None

    def _call_cost(self, rec: dict[str, Any], prompt_tokens: int | None, completion_tokens: int | None) -> float | None:
        """USD of one call from its model, backend and endpoint (llm/pricing.py), as the episode's cost."""
        backend = rec.get("backend")
        if not isinstance(backend, str) or prompt_tokens is None or completion_tokens is None:
            return None
        from ..llm.pricing import cost_usd, load_prices, price_of

        if getattr(self, "_prices", None) is None:
            self._prices = load_prices()
        model = rec.get("model")  # a local backend is free whatever its model (price_of)
        base_url = rec.get("base_url") if isinstance(rec.get("base_url"), str) else None
        cost = cost_usd(prompt_tokens, completion_tokens,
                        price_of(model if isinstance(model, str) else None, backend, base_url, self._prices))
        return None if cost is None else round(cost, 9)
