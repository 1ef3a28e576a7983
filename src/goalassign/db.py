"""SQLite connections shared by the results store and the LLM call cache.

Several threads and processes may open one file at once (a run's workers share
the LLM answer cache). Every wait for another connection's lock goes through
SQLite's busy timeout, :data:`BUSY_TIMEOUT`, which :func:`connect` sets before
its first statement. The one step that SQLite does not wait on by itself,
switching a new file to the WAL journal, is retried here for as long.
"""

from __future__ import annotations

import sqlite3
from collections.abc import Callable
from pathlib import Path

#: Seconds a connection waits for another writer's lock (sqlite3's busy timeout).
BUSY_TIMEOUT = 30.0

#: What :func:`connect` calls with a new connection (see its ``check`` and ``setup``).
Step = Callable[[sqlite3.Connection], None]


def connect(path: str | Path, *, readonly: bool = False, check_same_thread: bool = True,
            check: Step | None = None, setup: Step | None = None) -> sqlite3.Connection:
    """An autocommit connection (explicit transactions only) with a busy timeout.

    Writable connections use the WAL journal with ``synchronous=NORMAL``: readers never
    block the writer, and a killed process loses at most its uncommitted transaction.
    ``check(con)`` runs first, before anything can be written (the journal mode is
    written into the file's header), so it can refuse a foreign database untouched.

    ``setup(con)`` (writable connections only) creates what the file must hold, such as a
    table. With it, ``check`` and ``setup`` run in one ``BEGIN IMMEDIATE`` transaction: the
    check sees the file that ``setup`` then changes, and connections that open a new file
    together queue on its write lock (each waiting up to :data:`BUSY_TIMEOUT`) instead of
    failing with "database is locked". A failed check or setup changes nothing.

    A read-only connection opens the file by URI (``mode=ro``) and never writes. A WAL
    database in a read-only folder, without its ``-shm`` file, cannot be opened that way;
    it is then opened ``immutable=1`` (nobody can be writing in a read-only folder).
    Raises ``sqlite3.Error`` (the connection closed) when the file cannot be used.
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
            _closing_on_error(con, check)
        return con
    # sqlite3.connect sets the busy timeout (sqlite3_busy_timeout) before any statement runs.
    con = sqlite3.connect(p, timeout=BUSY_TIMEOUT, isolation_level=None, check_same_thread=check_same_thread)
    _closing_on_error(con, lambda c: _prepare(c, check, setup))
    return con


def _prepare(con: sqlite3.Connection, check: Step | None, setup: Step | None) -> None:
    """Check and set up a writable connection (see :func:`connect`), then switch it to WAL."""
    if setup is not None:
        con.execute("BEGIN IMMEDIATE")  # waits (busy timeout) for any other writer
        if check is not None:
            check(con)
        setup(con)
        con.execute("COMMIT")
    elif check is not None:
        check(con)
    _journal_wal(con)
    con.execute("PRAGMA synchronous=NORMAL")


def _busy(exc: BaseException) -> bool:
    """Whether ``exc`` is SQLite's "database is locked" (SQLITE_BUSY or SQLITE_LOCKED, any extended code)."""
    code = getattr(exc, "sqlite_errorcode", None)
    return (isinstance(exc, sqlite3.OperationalError) and code is not None
            and code & 0xFF in (sqlite3.SQLITE_BUSY, sqlite3.SQLITE_LOCKED))


def _journal_wal(con: sqlite3.Connection) -> None:
    """``PRAGMA journal_mode=WAL``, retried while the file is locked, for up to :data:`BUSY_TIMEOUT`.

    Switching a file to WAL needs it to itself for a moment, and SQLite answers
    SQLITE_BUSY at once, without its busy handler, while another connection
    holds the file's write lock (another process creating the tables of the
    same new cache). A file that is already WAL needs no lock and passes on
    the first try, which spares importing tenacity (about 0.09 s).
    """
    try:
        con.execute("PRAGMA journal_mode=WAL")
        return
    except sqlite3.OperationalError as exc:
        if not _busy(exc):
            raise
    from tenacity import Retrying, retry_if_exception, stop_after_delay, wait_random

    for attempt in Retrying(retry=retry_if_exception(_busy), stop=stop_after_delay(BUSY_TIMEOUT),
                            wait=wait_random(0.001, 0.05), reraise=True):
        with attempt:
            con.execute("PRAGMA journal_mode=WAL")


def _closing_on_error(con: sqlite3.Connection, step: Step) -> None:
    """Run ``step(con)``; on any error close ``con`` (rolling back what it began) and re-raise."""
    try:
        step(con)
    except BaseException:
        con.close()
        raise
