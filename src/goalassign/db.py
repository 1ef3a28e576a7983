"""SQLite connections shared by the results store and the LLM call cache."""

from __future__ import annotations

import sqlite3
from collections.abc import Callable
from pathlib import Path

#: Seconds a connection waits for another writer's lock (sqlite3's busy timeout).
BUSY_TIMEOUT = 30.0


def connect(path: str | Path, *, readonly: bool = False, check_same_thread: bool = True,
            check: Callable[[sqlite3.Connection], None] | None = None) -> sqlite3.Connection:
    """An autocommit connection (explicit transactions only) with a busy timeout.

    Writable connections use the WAL journal with ``synchronous=NORMAL``: readers never
    block the writer, and a killed process loses at most its uncommitted transaction.
    ``check(con)`` runs first, before anything can be written (the journal mode is
    written into the file's header), so it can refuse a foreign database untouched.

    A read-only connection opens the file by URI (``mode=ro``) and never writes. A WAL
    database in a read-only folder, without its ``-shm`` file, cannot be opened that way;
    it is then opened ``immutable=1`` (nobody can be writing in a read-only folder).
    """
    p = Path(path)
    if readonly:
        uri = p.resolve().as_uri()
        con = sqlite3.connect(uri + "?mode=ro", uri=True, timeout=BUSY_TIMEOUT,
                              isolation_level=None, check_same_thread=check_same_thread)
        try:
            con.execute("SELECT COUNT(*) FROM sqlite_master").fetchone()
        except sqlite3.OperationalError:
            con.close()
            con = sqlite3.connect(uri + "?mode=ro&immutable=1", uri=True, timeout=BUSY_TIMEOUT,
                                  isolation_level=None, check_same_thread=check_same_thread)
        if check is not None:
            _checked(con, check)
        return con
    con = sqlite3.connect(p, timeout=BUSY_TIMEOUT, isolation_level=None, check_same_thread=check_same_thread)
    if check is not None:
        _checked(con, check)
    con.execute("PRAGMA journal_mode=WAL")
    con.execute("PRAGMA synchronous=NORMAL")
    return con


def _checked(con: sqlite3.Connection, check: Callable[[sqlite3.Connection], None]) -> None:
    try:
        check(con)
    except BaseException:
        con.close()
        raise
