"""Run-time options that do not change results (so they are not part of a strategy's fingerprint)."""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any


class CallCounter:
    """Model calls counted as they happen, from any thread: what a run's progress line shows while
    its LLM episodes are still running (each episode's stats count its calls only at its end).

    :meth:`add` is called once per real model call (not a cache hit, not a dry run), as soon as
    its answer or its failure is back, and then calls ``on_add`` with the new total (from the
    calling thread). A copy sent to another process (a Ray task) is a fresh counter, without
    ``on_add``, that nobody reads: there, only the episodes' own stats count.
    """

    def __init__(self, on_add: Callable[[int], None] | None = None) -> None:
        self._lock = threading.Lock()
        self._n = 0
        self._on_add = on_add

    def add(self, n: int = 1) -> None:
        """Count ``n`` more calls."""
        with self._lock:
            self._n += n
            total = self._n
        if self._on_add is not None:
            self._on_add(total)

    @property
    def value(self) -> int:
        """The calls counted so far."""
        return self._n

    def __getstate__(self) -> dict[str, Any]:
        return {}  # a lock does not pickle, and a copy elsewhere counts on its own

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__init__()  # type: ignore[misc]


def terminal_progress(every_s: float = 5.0) -> CallCounter | None:
    """A counter that prints ``llm: N model calls, T s`` on stderr, at the first call and then at most
    every ``every_s`` seconds, when stderr is a terminal (``simulate`` and ``bench`` on an LLM strategy);
    None otherwise, so that piped or captured output stays as it was."""
    if not sys.stderr.isatty():
        return None
    t0 = time.perf_counter()
    last = [-float("inf")]
    lock = threading.Lock()

    def show(total: int) -> None:
        now = time.perf_counter()
        with lock:
            if now - last[0] < every_s:
                return
            last[0] = now
        print(f"llm: {total} model call{'' if total == 1 else 's'}, {now - t0:.0f} s", file=sys.stderr, flush=True)

    return CallCounter(show)


@dataclass(frozen=True)
class Runtime:
    """Where LLM policies cache and record, and whether they may call a model at all.

    ``cache_path``: SQLite file of the model-call cache (None: the user cache
    folder, ``~/.cache/goalassign/llm-cache.sqlite``, or ``$GOALASSIGN_CACHE``).
    ``use_cache``: False bypasses the cache (``--no-cache``).
    ``records_dir``: folder for JSONL call records and content-addressed images.
    ``dry_run``: build prompts (and images) but call no model.
    ``calls``: a :class:`CallCounter` that every real model call adds to as it happens (None: none);
    not compared, so two runtimes that differ only in it are equal.
    """

    cache_path: Path | None = None
    use_cache: bool = True
    records_dir: Path | None = None
    dry_run: bool = False
    calls: CallCounter | None = field(default=None, compare=False, repr=False)
