"""Where tasks run: inline, in threads, in a process pool or as Ray tasks, behind one interface.

An :class:`Executor` takes tasks (a picklable module-level function and its
argument, with a ``tag`` the caller chooses) and hands back what finished::

    ex = ProcessExecutor(workers=4)
    for i, job in enumerate(jobs):
        ex.submit(work, job, tag=i)
    drive([ex], handle, until=lambda: done == len(jobs))
    ex.stop()

``poll(timeout)`` returns the tasks finished since the last call, each a
:class:`Done` (its return value) or a :class:`Lost` (the exception that ended
it); ``stop()`` abandons what is still running (workers are terminated) and a
later ``poll(0)`` still returns what had finished before the stop. One driver
loop, :func:`drive`, serves ``goalassign bench`` and ``goalassign run``.

* :class:`InlineExecutor` runs a task when polled, in the caller's thread;
* :class:`ThreadExecutor` runs ``threads`` tasks at once in daemon threads
  (LLM episodes: they wait on a server, not on a core);
* :class:`ProcessExecutor` runs them in a ``ProcessPoolExecutor`` whose workers
  die with their driver (:func:`worker_init`);
* :class:`RayExecutor` runs them as Ray tasks, at most ``limit`` in flight,
  each reserving ``cpus`` (0 for LLM episodes).
"""

from __future__ import annotations

import contextlib
import functools
import os
import queue
import signal
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from ..errors import InputError
from ..fileio import clip
from ..redact import mask_text


@dataclass(frozen=True)
class Done:
    """A task that returned ``value``."""

    tag: Any
    value: Any


@dataclass(frozen=True)
class Lost:
    """A task that ended with ``error`` (a worker crash, an exception it did not catch)."""

    tag: Any
    error: BaseException

    @property
    def message(self) -> str:
        return f"{type(self.error).__name__}: {self.error}"


Finished = Done | Lost


class Executor:
    """Runs submitted tasks; see the module docstring."""

    def submit(self, fn: Callable[[Any], Any], arg: Any, tag: Any) -> None:
        raise NotImplementedError

    def poll(self, timeout: float) -> list[Finished]:
        """Tasks finished since the last call, waiting up to ``timeout`` seconds for the first."""
        raise NotImplementedError

    def stop(self) -> None:
        """Abandon the tasks not finished yet (idempotent)."""


class _Queued(Executor):
    """An executor whose tasks finish in other threads or processes and land in one queue."""

    def __init__(self) -> None:
        self._out: queue.Queue[Finished] = queue.Queue()
        self._stopped = threading.Event()

    def poll(self, timeout: float) -> list[Finished]:
        got: list[Finished] = []
        try:
            got.append(self._out.get(timeout=timeout) if timeout > 0 else self._out.get_nowait())
            while True:
                got.append(self._out.get_nowait())
        except queue.Empty:
            pass
        return got


class InlineExecutor(Executor):
    """Runs one task per :meth:`poll`, in the calling thread (no process, no pickling)."""

    def __init__(self) -> None:
        self._tasks: deque[tuple[Callable[[Any], Any], Any, Any]] = deque()
        self._stopped = False

    def submit(self, fn: Callable[[Any], Any], arg: Any, tag: Any) -> None:
        self._tasks.append((fn, arg, tag))

    def poll(self, timeout: float) -> list[Finished]:
        if self._stopped or not self._tasks:
            return []
        fn, arg, tag = self._tasks.popleft()
        try:
            return [Done(tag, fn(arg))]
        except Exception as exc:
            return [Lost(tag, exc)]

    def stop(self) -> None:
        self._stopped = True
        self._tasks.clear()


class ThreadExecutor(_Queued):
    """``threads`` daemon threads run the tasks; a result that lands after :meth:`stop` is dropped."""

    def __init__(self, threads: int) -> None:
        super().__init__()
        self._jobs: deque[tuple[Callable[[Any], Any], Any, Any]] = deque()
        self._threads = max(1, threads)
        self._alive = 0
        self._lock = threading.Lock()  # a job is never queued while the last thread is leaving

    def submit(self, fn: Callable[[Any], Any], arg: Any, tag: Any) -> None:
        with self._lock:
            self._jobs.append((fn, arg, tag))
            if self._alive >= self._threads:
                return
            self._alive += 1
        threading.Thread(target=self._work, daemon=True, name="goalassign-task").start()

    def _work(self) -> None:
        while True:
            with self._lock:
                if self._stopped.is_set() or not self._jobs:
                    self._alive -= 1
                    return
                fn, arg, tag = self._jobs.popleft()
            try:
                item: Finished = Done(tag, fn(arg))
            except Exception as exc:
                item = Lost(tag, exc)
            if not self._stopped.is_set():
                self._out.put(item)

    def stop(self) -> None:
        self._stopped.set()


class ProcessExecutor(_Queued):
    """A process pool; :meth:`stop` terminates its workers (found by the pids they report at start)."""

    def __init__(self, workers: int) -> None:
        super().__init__()
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        self._pids: Any = multiprocessing.SimpleQueue()
        self._pool = ProcessPoolExecutor(max_workers=workers, initializer=worker_init, initargs=(self._pids,))
        self._running = 0
        self._lock = threading.Lock()

    def submit(self, fn: Callable[[Any], Any], arg: Any, tag: Any) -> None:
        with self._lock:
            self._running += 1
        fut = self._pool.submit(fn, arg)
        fut.add_done_callback(functools.partial(self._done, tag=tag))

    def _done(self, fut: Any, tag: Any) -> None:
        with self._lock:
            self._running -= 1
        if fut.cancelled() or self._stopped.is_set():  # abandoned: what ends after stop() is not reported
            return
        exc = fut.exception()
        self._out.put(Lost(tag, exc) if exc is not None else Done(tag, fut.result()))

    def stop(self) -> None:
        if self._stopped.is_set():
            return
        self._stopped.set()
        import multiprocessing

        with self._lock:
            idle = self._running == 0
        if idle:  # every task is done: let the workers exit on their own
            self._pool.shutdown(wait=True)
            return
        self._pool.shutdown(wait=False, cancel_futures=True)
        ours: set[int] = set()
        while not self._pids.empty():
            ours.add(int(self._pids.get()))
        for p in multiprocessing.active_children():  # live children only: a pid here is not reused yet
            if p.pid in ours:
                p.terminate()


def ray_address(address: str | None) -> str | None:
    """The Ray cluster to join: ``address``, else ``$RAY_ADDRESS``, else None (a local cluster)."""
    return address or os.environ.get("RAY_ADDRESS") or None


def check_ray(address: str | None) -> Any:
    """The ``ray`` module, once it can serve ``address`` (:func:`ray_address`); :class:`InputError` when Ray
    is missing, or when a ``ray://`` address needs Ray Client (``ray[client]``) and it is not installed."""
    try:
        import ray
    except ImportError:
        raise InputError("--executor ray needs Ray: pip install 'goalassign[ray]'") from None
    address = ray_address(address)
    if address and address.startswith("ray://"):
        try:
            from ray._private.utils import get_ray_client_dependency_error
        except ImportError:  # another Ray version: ray.init says it, in RayExecutor
            return ray
        if get_ray_client_dependency_error() is not None:
            raise InputError(f"--executor ray: the address {mask_text(address)} needs Ray Client: "
                             "pip install 'ray[client]'")
    return ray


class RayExecutor(Executor):
    """Ray tasks (a local cluster of ``workers`` CPUs, or ``address``), at most ``limit`` in flight."""

    def __init__(self, workers: int, address: str | None = None, *, cpus: float = 1.0,
                 limit: int | None = None) -> None:
        ray = check_ray(address)
        if not ray.is_initialized():
            address = ray_address(address)
            try:
                if address:
                    ray.init(address=address, log_to_driver=False)
                else:
                    ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
            except Exception as exc:  # Ray's own errors: no cluster there, a version mismatch, ...
                where = f"at {mask_text(address)}" if address else "locally"
                raise InputError(f"--executor ray: cannot start Ray {where}: {type(exc).__name__}: "
                                 f"{clip(' '.join(str(exc).split()), 160)}") from None
        self._ray = ray
        self._cpus = cpus
        self._limit = limit
        self._remote: dict[Callable[[Any], Any], Any] = {}
        self._backlog: deque[tuple[Callable[[Any], Any], Any, Any]] = deque()
        self._refs: dict[Any, Any] = {}  # ObjectRef -> tag
        self._stopped = False

    def submit(self, fn: Callable[[Any], Any], arg: Any, tag: Any) -> None:
        self._backlog.append((fn, arg, tag))
        self._launch()

    def _launch(self) -> None:
        while self._backlog and not self._stopped and (self._limit is None or len(self._refs) < self._limit):
            fn, arg, tag = self._backlog.popleft()
            remote = self._remote.get(fn)
            if remote is None:
                remote = self._remote[fn] = self._ray.remote(num_cpus=self._cpus)(fn)
            self._refs[remote.remote(arg)] = tag

    def poll(self, timeout: float) -> list[Finished]:
        if self._stopped or not self._refs:
            if timeout > 0 and not self._stopped:
                time.sleep(min(timeout, 0.05))
            return []
        ready, _ = self._ray.wait(list(self._refs), num_returns=1, timeout=timeout)
        if ready:  # and whatever else is ready by now
            ready, _ = self._ray.wait(list(self._refs), num_returns=len(self._refs), timeout=0)
        got: list[Finished] = []
        for ref in ready:
            tag = self._refs.pop(ref)
            try:
                got.append(Done(tag, self._ray.get(ref)))
            except Exception as exc:
                got.append(Lost(tag, exc))
        self._launch()
        return got

    def stop(self) -> None:
        if self._stopped:
            return
        self._stopped = True
        self._backlog.clear()
        for ref in self._refs:
            with contextlib.suppress(Exception):
                self._ray.cancel(ref, force=True)


def drive(executors: Sequence[Executor], handle: Callable[[Finished], None], *, until: Callable[[], bool],
          idle: Callable[[], None] | None = None, poll_s: float = 0.25) -> None:
    """Hand every finished task of ``executors`` to ``handle`` until ``until()`` holds.

    Checks ``until`` after each task (so an interrupt flag stops between tasks) and
    calls ``idle`` whenever a poll round finds nothing. Returns at once without executors.
    """
    while executors and not until():
        got = False
        for ex in executors:
            for item in ex.poll(0.0 if got else poll_s / len(executors)):
                got = True
                handle(item)
                if until():
                    return
        if not got and idle is not None:
            idle()


def drain(executors: Sequence[Executor]) -> list[Finished]:
    """What finished before a :meth:`Executor.stop` and was not polled yet."""
    return [item for ex in executors for item in ex.poll(0.0)]


def worker_init(pids: Any = None) -> None:
    """Pool workers: Ctrl-C is the driver's business, and a worker dies with its driver.

    A driver killed with ``kill -9`` cannot shut its pool down, and its workers would
    wait on their task queue forever: on Linux the kernel kills them
    (``PR_SET_PDEATHSIG``); elsewhere a watchdog thread notices the new parent.
    ``pids`` (a ``multiprocessing`` queue) receives this worker's pid, so that the
    driver can terminate exactly its own workers.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if pids is not None:
        pids.put(os.getpid())
    parent = os.getppid()
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(1, int(signal.SIGKILL), 0, 0, 0)  # PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass
    if os.getppid() != parent:  # the driver died before prctl took effect
        os._exit(1)

    def _watch() -> None:
        while True:
            time.sleep(1.0)
            if os.getppid() != parent:
                os._exit(1)

    threading.Thread(target=_watch, daemon=True, name="goalassign-parent-watch").start()
