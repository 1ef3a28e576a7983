"""SQLite connections shared by the results store and the LLM call cache."""

from __future__ import annotations

import sqlite3
from pathlib import Path

#: Seconds a connection waits for another writer's lock (sqlite3's busy timeout).
BUSY_TIMEOUT = 30.0


def connect(path: str | Path, *, readonly: bool = False, check_same_thread: bool = True) -> sqlite3.Connection:
    """An autocommit connection (explicit transactions only) with a busy timeout.

    Writable connections use the WAL journal with ``synchronous=NORMAL``: readers never
    block the writer, and a killed process loses at most its uncommitted transaction.
    A read-only connection opens the file by URI (``mode=ro``) and never writes.
    """
    p = Path(path)
    if readonly:
        return sqlite3.connect(p.resolve().as_uri() + "?mode=ro", uri=True, timeout=BUSY_TIMEOUT,
                               isolation_level=None, check_same_thread=check_same_thread)
    con = sqlite3.connect(p, timeout=BUSY_TIMEOUT, isolation_level=None, check_same_thread=check_same_thread)
    con.execute("PRAGMA journal_mode=WAL")
    con.execute("PRAGMA synchronous=NORMAL")
    return con
