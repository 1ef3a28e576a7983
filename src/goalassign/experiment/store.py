"""The results store: one SQLite file (``results.sqlite``) per experiment folder.

Tables
    ``runs``        one row per ``goalassign run`` invocation: package version, git commit,
                    experiment file and its hash, Python, platform, start/end, status.
    ``worlds``      world id -> number of agents, size, content hash and the scenario JSON.
    ``strategies``  name -> fingerprint, options JSON, the model actually used, notes.
    ``episodes``    one row per (world, strategy, trial): EpisodeResult fields as columns,
                    arrivals / finished_on / paths / steps / stats as JSON.
    ``calls``       one row per LLM call of an episode.

An episode and its calls are written in one transaction, so a finished episode
is either entirely there or not at all. The database runs in WAL mode with
``synchronous=NORMAL``: a killed process (even ``kill -9``) loses at most the
episodes that had not been committed. Only the driver process writes.
"""

from __future__ import annotations

import hashlib
import json
import platform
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

STORE_NAME = "results.sqlite"
SCHEMA_VERSION = 1

SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT);
CREATE TABLE IF NOT EXISTS runs (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    started TEXT NOT NULL, ended TEXT, status TEXT NOT NULL,
    package_version TEXT, git_commit TEXT, experiment_file TEXT, experiment_hash TEXT,
    experiment TEXT, python TEXT, platform TEXT, argv TEXT, executor TEXT, workers INTEGER,
    full INTEGER, episodes_written INTEGER DEFAULT 0, notes TEXT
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
    core = {k: data[k] for k in ("size", "agents", "goals", "obstacles")}
    blob = json.dumps(core, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def _int(v: Any) -> int | None:
    return None if v is None else int(v)


def _float(v: Any) -> float | None:
    return None if v is None else float(v)


class Store:
    """A results store (``OUTDIR/results.sqlite``)."""

    def __init__(self, path: str | Path, *, create: bool = True, readonly: bool = False) -> None:
        p = Path(path)
        if p.is_dir() or p.suffix.lower() not in (".sqlite", ".db", ".sqlite3"):
            p = p / STORE_NAME  # an experiment folder (even one named like runs/v1.5)
        self.path = p
        if not p.exists():
            if not create:
                raise InputError("no results store here (run `goalassign run` first)", p.parent)
            p.parent.mkdir(parents=True, exist_ok=True)
        self.db = connect(p, readonly=readonly, check_same_thread=False)
        self.db.row_factory = sqlite3.Row
        if not readonly:
            self.db.executescript(SCHEMA)
            self.db.execute("INSERT OR IGNORE INTO meta VALUES ('schema_version', ?)", (str(SCHEMA_VERSION),))
        else:
            tables = {r[0] for r in self.db.execute("SELECT name FROM sqlite_master WHERE type='table'")}
            if "episodes" not in tables:
                raise InputError("not a goalassign results store", p)

    def close(self) -> None:
        self.db.close()

    def __enter__(self) -> Store:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @contextmanager
    def transaction(self) -> Iterator[sqlite3.Connection]:
        self.db.execute("BEGIN IMMEDIATE")
        try:
            yield self.db
        except BaseException:
            self.db.execute("ROLLBACK")
            raise
        else:
            self.db.execute("COMMIT")

    # ---------------------------------------------------------------- runs
    def start_run(self, *, experiment_file: str | None, experiment_hash: str, experiment_json: str,
                  argv: list[str], executor: str, workers: int, full: bool, notes: list[str]) -> int:
        from .. import __version__

        with self.transaction() as db:
            cur = db.execute(
                "INSERT INTO runs (started, status, package_version, git_commit, experiment_file, "
                "experiment_hash, experiment, python, platform, argv, executor, workers, full, notes) "
                "VALUES (?, 'running', ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (_now(), __version__, git_commit(), experiment_file, experiment_hash, experiment_json,
                 sys.version.split()[0], platform.platform(), json.dumps(argv), executor, workers,
                 int(full), json.dumps(notes)),
            )
            return int(cur.lastrowid or 0)

    def end_run(self, run_id: int, status: str) -> None:
        """Close a run; its episode count is read from the store (exact even after an interrupt)."""
        with self.transaction() as db:
            db.execute("UPDATE runs SET ended=?, status=?, episodes_written="
                       "(SELECT COUNT(*) FROM episodes WHERE run_id=?) WHERE id=?",
                       (_now(), status, run_id, run_id))

    def runs(self) -> list[dict[str, Any]]:
        return [dict(r) for r in self.db.execute("SELECT * FROM runs ORDER BY id")]

    # ---------------------------------------------------------------- worlds
    def register_worlds(self, worlds: Iterable[tuple[str, dict[str, Any]]]) -> None:
        """Record the worlds; a known id with different contents is refused."""
        known = {r["world"]: r["hash"] for r in self.db.execute("SELECT world, hash FROM worlds")}
        new = []
        for pos, (wid, data) in enumerate(worlds):
            h = scenario_hash(data)
            if wid in known:
                if known[wid] != h:
                    raise InputError(
                        f"world {wid!r} in this store is a different world (other preset, seed or file); "
                        "use a new out folder", self.path.parent)
                continue
            new.append((wid, pos, len(data["agents"]), int(data["size"]), h, json.dumps(data)))
        if new:
            with self.transaction() as db:
                db.executemany("INSERT INTO worlds VALUES (?, ?, ?, ?, ?, ?)", new)

    def world(self, wid: str) -> dict[str, Any] | None:
        row = self.db.execute("SELECT scenario FROM worlds WHERE world=?", (wid,)).fetchone()
        return None if row is None else json.loads(row["scenario"])

    def worlds(self) -> list[dict[str, Any]]:
        return [dict(r) for r in self.db.execute(
            "SELECT world, position, agents, size, hash FROM worlds ORDER BY position, world")]

    # ---------------------------------------------------------------- strategies
    def check_strategy(self, name: str, fingerprint: str, options: dict[str, Any]) -> None:
        """Raise :class:`InputError` if ``name`` has stored episodes made with other options."""
        row = self.db.execute("SELECT fingerprint, options FROM strategies WHERE name=?", (name,)).fetchone()
        if row is not None and row["fingerprint"] != fingerprint:
            n = self.db.execute("SELECT COUNT(*) FROM episodes WHERE strategy=?", (name,)).fetchone()[0]
            if n:
                old = json.loads(row["options"])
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
                (name, fingerprint, policy, json.dumps(options, sort_keys=True), json.dumps(configured, sort_keys=True),
                 model_used, int(fallback), note, position, world_limit, int(skipped)),
            )

    def strategies(self) -> list[dict[str, Any]]:
        out = []
        for r in self.db.execute("SELECT * FROM strategies ORDER BY position, name"):
            d = dict(r)
            d["options"] = json.loads(d["options"])
            d["configured"] = json.loads(d["configured"]) if d["configured"] else {}
            out.append(d)
        return out

    # ---------------------------------------------------------------- episodes
    def done_keys(self) -> dict[tuple[str, str, int], int | None]:
        """(world, strategy, trial) -> seed of every finished episode."""
        return {(r[0], r[1], int(r[2])): r[3] for r in
                self.db.execute("SELECT world, strategy, trial, seed FROM episodes")}

    def add_episode(self, result: dict[str, Any], *, trial: int, seed: int, run_id: int,
                    wall_s: float | None = None) -> bool:
        """Commit one finished episode and its LLM calls atomically; False if it was already there."""
        stats = dict(result.get("stats") or {})
        row = {
            "world": result["world"], "strategy": result["strategy"], "trial": trial, "seed": seed,
            "agents": result["k"], "execution": result["execution"], "ranking": result["ranking"],
            "makespan": result["makespan"], "failed": int(bool(result["failed"])),
            "collisions": result["collisions"], "static_makespan": _int(result.get("static_makespan")),
            "optimal_makespan": _int(result.get("optimal_makespan")),
            "sum_of_costs": _int(result.get("sum_of_costs")),
            "calls": _int(stats.get("calls")), "prompt_tokens": _int(stats.get("prompt_tokens")),
            "completion_tokens": _int(stats.get("completion_tokens")),
            "cost_usd": _float(stats.get("cost_usd")),
            "error": result.get("error"), "wall_s": wall_s, "run_id": run_id, "finished_at": _now(),
            "initial_targets": result.get("initial_targets"), "arrivals": result.get("arrivals"),
            "finished_on": result.get("finished_on"), "paths": result.get("paths"),
            "steps": result.get("steps"), "stats": stats,
        }
        values = [json.dumps(row[c]) if c in JSON_COLUMNS else row[c] for c in EPISODE_COLUMNS]
        calls = []
        for seq, rec in enumerate(result.get("calls") or []):
            usage = rec.get("usage") if isinstance(rec.get("usage"), dict) else {}
            cached = rec.get("cached", rec.get("cache_hit"))
            calls.append((
                row["world"], row["strategy"], trial, seq, _int(rec.get("t", rec.get("step"))),
                _int(rec.get("agent")), rec.get("model"), rec.get("status"),
                None if cached is None else int(bool(cached)),
                _int(rec.get("prompt_tokens", usage.get("prompt_tokens"))),
                _int(rec.get("completion_tokens", usage.get("completion_tokens"))),
                _float(rec.get("cost_usd")), _float(rec.get("latency_s", rec.get("latency"))),
                json.dumps(rec, default=str),
            ))
        try:
            with self.transaction() as db:
                db.execute(f"INSERT INTO episodes ({', '.join(EPISODE_COLUMNS)}) VALUES "
                           f"({', '.join('?' * len(EPISODE_COLUMNS))})", values)
                db.executemany(
                    "INSERT INTO calls (world, strategy, trial, seq, t, agent, model, status, cached, "
                    "prompt_tokens, completion_tokens, cost_usd, latency_s, record) "
                    "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)", calls)
        except sqlite3.IntegrityError:
            return False
        return True

    def episodes(self, *, strategy: str | None = None, world: str | None = None,
                 heavy: bool = False) -> list[dict[str, Any]]:
        """Episode rows; ``heavy`` adds paths and steps (decoded)."""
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
        for r in self.db.execute(sql, args):
            d = dict(r)
            for c in JSON_COLUMNS:
                if c in d and d[c] is not None:
                    d[c] = json.loads(d[c])
            d["failed"] = bool(d["failed"])
            out.append(d)
        return out

    def calls(self) -> list[dict[str, Any]]:
        return [dict(r) for r in self.db.execute("SELECT * FROM calls ORDER BY world, strategy, trial, seq")]

    def count(self, table: str = "episodes") -> int:
        assert table in ("episodes", "calls", "worlds", "strategies", "runs")
        return int(self.db.execute(f"SELECT COUNT(*) FROM {table}").fetchone()[0])
