"""Content-addressed on-disk cache of model answers (SQLite).

The key is the SHA-256 of the canonical JSON of everything that decides an
answer: the backend's identity (backend name, base URL or model file, model
name), the request parameters (temperature, seed, max_tokens, structured
mode and schema) and the messages themselves (images included, as their data
URLs). The API key is never part of it. Running the same experiment twice
makes no model call the second time.

Safe for concurrent use by threads and processes: one connection per thread
and process, WAL journal, a busy timeout, and one short transaction per read
or write. Opening waits on SQLite's lock and never fails on it: each
connection checks the file and creates the table in one ``BEGIN IMMEDIATE``
transaction (:func:`goalassign.db.connect`), so many workers may open a new
cache file at once. Only successful answers are stored.

Default file: ``$GOALASSIGN_CACHE``, else ``~/.cache/goalassign/llm-cache.sqlite``.
"""

from __future__ import annotations

import hashlib
import json
import os
import sqlite3
import threading
import time
from pathlib import Path
from typing import Any

from ..db import connect
from ..errors import InputError

SCHEMA_VERSION = 1


def default_cache_path() -> Path:
    env = os.environ.get("GOALASSIGN_CACHE")
    if env:
        return Path(env).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "goalassign" / "llm-cache.sqlite"


def cache_key(identity: dict[str, Any], params: dict[str, Any], messages: list[dict[str, Any]]) -> str:
    """SHA-256 hex of the canonical JSON of (identity, params, messages)."""
    blob = json.dumps({"v": SCHEMA_VERSION, "identity": identity, "params": params, "messages": messages},
                      sort_keys=True, separators=(",", ":"), ensure_ascii=False)
    return hashlib.sha256(blob.encode("utf-8")).hexdigest()


def _only_answers(con: sqlite3.Connection) -> None:
    """Refuse (before anything is written) a database that is not an answer cache."""
    tables = {r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type='table'")}
    if tables - {"answers"}:
        raise sqlite3.DatabaseError(f"it is another database (tables {', '.join(sorted(tables))[:120]})")


def _create_table(con: sqlite3.Connection) -> None:
    """The cache's one table (in the transaction of :func:`_only_answers`; nothing if it exists)."""
    con.execute("CREATE TABLE IF NOT EXISTS answers ("
                " key TEXT PRIMARY KEY, value TEXT NOT NULL, created REAL NOT NULL)")


class Cache:
    """``get(key)`` / ``put(key, value)`` of JSON-able dicts in one SQLite file."""

    def __init__(self, path: str | Path | None = None) -> None:
        self.path = Path(path).expanduser() if path is not None else default_cache_path()
        self._local = threading.local()
        self._pid = os.getpid()
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._conn()
        except (sqlite3.Error, OSError) as exc:
            self.close()
            raise InputError(f"cannot use this file as the LLM answer cache: {' '.join(str(exc).split())[:200]}",
                             self.path) from None

    def _conn(self) -> sqlite3.Connection:
        """This thread's connection, opened (checked, table created) on its first use."""
        con: sqlite3.Connection | None = getattr(self._local, "con", None)
        if con is None or self._pid != os.getpid():  # after fork: never reuse the parent's connection
            self._pid = os.getpid()
            con = connect(self.path, check=_only_answers, setup=_create_table)
            self._local.con = con
        return con

    def get(self, key: str) -> dict[str, Any] | None:
        row = self._conn().execute("SELECT value FROM answers WHERE key = ?", (key,)).fetchone()
        if row is None:
            return None
        try:
            value = json.loads(row[0])
        except ValueError:
            return None
        return value if isinstance(value, dict) else None

    def put(self, key: str, value: dict[str, Any]) -> None:
        text = json.dumps(value, sort_keys=True, ensure_ascii=False)
        self._conn().execute(
            "INSERT OR REPLACE INTO answers (key, value, created) VALUES (?, ?, ?)", (key, text, time.time())
        )

    def __len__(self) -> int:
        return int(self._conn().execute("SELECT COUNT(*) FROM answers").fetchone()[0])

    def close(self) -> None:
        con = getattr(self._local, "con", None)
        if con is not None:
            con.close()
            self._local.con = None
