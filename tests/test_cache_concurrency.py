"""Many threads and processes open one LLM answer cache at once, and none fails (issue 21, item 0).

A run's workers open the same cache file together; the first opens of a new file used to fail
now and then with "database is locked" (switching a new file to the WAL journal does not wait
on SQLite's lock by itself). Each round here starts from a fresh file: every process of a pool
(spawned, as the process executor's are) and every thread in it open the cache at the same
moment, several times over, writing and reading their own answers, and one cache object is
shared by all threads of a process (one connection per thread). Then every stored value is
read back in the test's process. A second test holds the moment of the race still: an open
that meets another opener's write lock on a new file waits for it instead of failing.
"""

from __future__ import annotations

import multiprocessing
import sqlite3
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

from goalassign.llm.cache import Cache, cache_key

ROUNDS = 10
PROCESSES = 3
THREADS = 8
#: Opens of a fresh cache object by each thread in a round (then one put and one get on it).
OPENS = 3
#: Seconds a barrier waits for the others before the round is given up (a hang, not a timing).
WAIT = 120

_start: Any = None


def _init(barrier: Any) -> None:
    """Pool initializer: the barrier at which the processes start each round together."""
    global _start
    _start = barrier


def _key(proc: int, thread: int, n: int) -> str:
    """A real cache key (as the model calls build them), one per process, thread and open."""
    return cache_key({"backend": "test", "model": "m"}, {"seed": proc, "temperature": 0.0},
                     [{"role": "user", "content": f"{proc}/{thread}/{n}"}])


def _value(proc: int, thread: int, n: int) -> dict[str, Any]:
    return {"text": f"answer {proc}/{thread}/{n}", "prompt_tokens": proc * 1000 + thread * 10 + n}


def _open_many(path: str, proc: int) -> list[str]:
    """In one process: THREADS threads open the cache at ``path`` OPENS times each, the first time at
    the same moment as every thread of every other process; then they share one cache object. The
    problems found, as lines."""
    problems: list[str] = []
    together = threading.Barrier(THREADS, action=lambda: _start.wait(WAIT))  # every process at once

    def report(t: int, exc: Exception) -> None:
        problems.append(f"process {proc} thread {t}: {type(exc).__name__}: {exc}")

    def open_own(t: int) -> None:
        try:
            together.wait(WAIT)
            for n in range(OPENS):
                cache = Cache(path)
                cache.put(_key(proc, t, n), _value(proc, t, n))
                got = cache.get(_key(proc, t, n))
                if got != _value(proc, t, n):
                    problems.append(f"process {proc} thread {t} open {n}: read back {got!r}")
                cache.close()
        except Exception as exc:  # every failure is reported, none ends the round early
            report(t, exc)

    def use_shared(t: int, shared: Cache) -> None:
        try:
            shared.put(_key(proc, t, OPENS), _value(proc, t, OPENS))  # on this thread's own connection
            if shared.get(_key(proc, t, OPENS)) != _value(proc, t, OPENS):
                problems.append(f"process {proc} thread {t}: the shared cache read back something else")
        except Exception as exc:
            report(t, exc)

    _in_threads(open_own)
    try:
        shared = Cache(path)
    except Exception as exc:
        report(-1, exc)
        return problems
    _in_threads(lambda t: use_shared(t, shared))
    return problems


def _in_threads(work: Callable[[int], None]) -> None:
    """``work(t)`` in THREADS threads at once; returns when all have ended."""
    threads = [threading.Thread(target=work, args=(t,)) for t in range(THREADS)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()


def test_many_threads_and_processes_open_a_new_cache_at_once(tmp_path: Path) -> None:
    ctx = multiprocessing.get_context("spawn")
    with ctx.Pool(PROCESSES, initializer=_init, initargs=(ctx.Barrier(PROCESSES),)) as pool:
        for r in range(ROUNDS):
            path = tmp_path / f"round{r}" / "llm-cache.sqlite"  # a fresh file (and folder) each round
            problems = [p for found in pool.starmap(_open_many, [(str(path), i) for i in range(PROCESSES)])
                        for p in found]
            assert not problems, f"round {r}: {len(problems)} problems, first: " + "; ".join(problems[:3])
            cache = Cache(path)
            assert len(cache) == PROCESSES * THREADS * (OPENS + 1)
            for proc in range(PROCESSES):
                for t in range(THREADS):
                    for n in range(OPENS + 1):
                        assert cache.get(_key(proc, t, n)) == _value(proc, t, n)
            cache.close()


def test_an_open_waits_for_a_writer_on_a_new_file_then_succeeds(tmp_path: Path) -> None:
    """A cache file just created by another opener (still in SQLite's rollback journal, its writer
    holding the write lock) makes an open wait, then succeed on the WAL journal.

    This is the moment of the race: switching a file to WAL while another connection writes it
    fails at once (SQLITE_BUSY without a wait), so an open that switched before checking under
    the write lock failed with "database is locked".
    """
    path = tmp_path / "c.sqlite"
    writer = sqlite3.connect(path, isolation_level=None)
    writer.execute("CREATE TABLE answers (key TEXT PRIMARY KEY, value TEXT NOT NULL, created REAL NOT NULL)")
    assert writer.execute("PRAGMA journal_mode").fetchone() == ("delete",)
    writer.execute("BEGIN IMMEDIATE")
    writer.execute("INSERT INTO answers VALUES ('k', '{\"text\": \"written\"}', 0)")
    seen: list[Any] = []

    def open_and_read() -> None:
        try:
            cache = Cache(path)
            seen.append(cache.get("k"))
            cache.close()
        except Exception as exc:
            seen.append(exc)

    reader = threading.Thread(target=open_and_read)
    reader.start()
    reader.join(0.5)
    assert not seen and reader.is_alive()  # waiting on the writer's lock: it neither failed nor read
    writer.execute("COMMIT")
    reader.join(WAIT)
    writer.close()
    assert seen == [{"text": "written"}]
    check = sqlite3.connect(path)
    assert check.execute("PRAGMA journal_mode").fetchone() == ("wal",)  # the file was switched after all
    check.close()
