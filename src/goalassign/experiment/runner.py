"""Run an experiment into its results store, resumably and in parallel.

The driver process alone writes the store. Work goes out as:

* CPU-bound strategies: one task per (world, trial) running every pending
  classical strategy on that world (distances computed once), in a
  ``ProcessPoolExecutor`` (``executor="process"``), as Ray tasks
  (``executor="ray"``) or inline (``workers=1``). Tasks get the scenario as a
  plain dict and rebuild it.
* LLM strategies: one episode per job, ``llm_concurrency`` of them at once in
  daemon threads of the driver (each LLM policy parallelises the agents of a
  step itself), sharing one call cache.

Finished episodes are committed one by one; a re-run skips them. Ctrl-C stops
cleanly: running CPU tasks are abandoned, finished ones are kept.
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
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError
from ..generate import GenerationError, generate_one
from ..records import EpisodeDone, EpisodeFailed, EpisodeRecord, TaskFailed, TaskOutcome
from ..redact import mask_text
from ..spec import StrategySpec
from ..vocab import ExecutorName
from ..world import Scenario, load_scenario
from .config import Experiment, Plan, experiment_hash, load_experiment, resolve_plan
from .store import Store

Executor = ExecutorName  # where episodes run (goalassign.vocab.EXECUTORS)


@dataclass
class WorldRef:
    wid: str
    index: int
    data: dict[str, Any]

    @property
    def agents(self) -> int:
        return len(self.data["agents"])


@dataclass
class RunSummary:
    """What one :func:`run_experiment` call did."""

    out: Path
    planned: int
    skipped: int
    written: int
    errors: list[str] = field(default_factory=list)
    interrupted: bool = False
    seconds: float = 0.0
    plan: Plan | None = None
    per_strategy: dict[str, int] = field(default_factory=dict)

    @property
    def status(self) -> str:
        if self.interrupted:
            return "interrupted"
        return "errors" if self.errors else "finished"


def episode_seed(seed: int, index: int, trial: int) -> int:
    """Seed of stochastic policies for world ``index``, trial ``trial`` (trial 0 = ``goalassign bench``)."""
    key = [int(seed), int(index), 1] + ([int(trial)] if trial else [])
    return int(np.random.SeedSequence(key).generate_state(1)[0])


def build_worlds(exp: Experiment) -> list[WorldRef]:
    """The experiment's worlds, in order, as scenario dicts (subset and first applied)."""
    w = exp.worlds
    refs: list[WorldRef] = []
    if w.preset is not None:
        gen = w.generator()
        indices = list(range(w.count))
        if w.subset is not None:
            wanted = set(w.subset)
            bad = [s for s in w.subset if not (s.startswith("w") and s[1:].isdigit() and int(s[1:]) < w.count)]
            if bad:
                raise InputError(f"worlds.subset: no generated world {bad[0]!r} (ids are w00000..w{w.count - 1:05d})")
            indices = [i for i in indices if f"w{i:05d}" in wanted]
        if w.first is not None:
            indices = indices[: w.first]
        for i in indices:
            try:
                sc, _ = generate_one(gen, w.seed, i)
            except GenerationError as exc:
                raise InputError(f"worlds: {exc}") from None
            refs.append(WorldRef(sc.name, i, sc.to_dict()))
        return refs
    assert w.dir is not None
    if not w.dir.is_dir():
        raise InputError("worlds.dir: no such folder", w.dir)
    files = sorted(p for p in w.dir.iterdir() if p.suffix.lower() in (".yaml", ".yml", ".json"))
    if not files:
        raise InputError("worlds.dir: no .yaml/.yml/.json scenario files", w.dir)
    for i, p in enumerate(files):
        sc = load_scenario(p)
        d = sc.to_dict()
        d["name"] = p.stem
        refs.append(WorldRef(p.stem, i, d))
    if w.subset is not None:
        known = {r.wid for r in refs}
        missing = [s for s in w.subset if s not in known]
        if missing:
            raise InputError(f"worlds.subset: no scenario {missing[0]!r} in {w.dir}")
        wanted = set(w.subset)
        refs = [r for r in refs if r.wid in wanted]
    if w.first is not None:
        refs = refs[: w.first]
    return refs


# ----------------------------------------------------------------- task bodies (run in workers)

CpuJob = tuple[dict[str, Any], int, list[tuple[str, int, int]], list[str], bool]


def run_cpu_task(job: CpuJob) -> list[TaskOutcome]:
    """All pending classical strategies on one world: ``(scenario, index, [(strategy, trial, seed)], specs, steps)``.

    Returns one :data:`~goalassign.records.TaskOutcome` per episode (done, or failed with its error).
    """
    from .. import run_strategy
    from ..distance import Distances

    data, _index, todo, spec_json, record_steps = job
    sc = Scenario.from_dict(data, name=data.get("name", ""))
    specs = {s.display_name: s for s in (StrategySpec.model_validate_json(j) for j in spec_json)}
    dist = Distances(sc)
    out: list[TaskOutcome] = []
    for name, trial, seed in todo:
        t0 = time.perf_counter()
        try:
            res = run_strategy(sc, specs[name], seed=seed, trial=trial, distances=dist, record_steps=record_steps)
            out.append(EpisodeDone(EpisodeRecord.from_result(res, trial=trial, seed=seed,
                                                             wall_s=time.perf_counter() - t0)))
        except Exception as exc:  # reported by the driver; the episode stays pending
            out.append(EpisodeFailed(name, trial, seed, sc.name, f"{type(exc).__name__}: {exc}",
                                     wall_s=time.perf_counter() - t0))
    return out


def _worker_init() -> None:
    """Pool workers: Ctrl-C is the driver's business, and a worker dies with its driver.

    A driver killed with ``kill -9`` cannot shut its pool down, and its workers would
    wait on their task queue forever: on Linux the kernel kills them
    (``PR_SET_PDEATHSIG``); elsewhere a watchdog thread notices the new parent.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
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


# ----------------------------------------------------------------- driver


class _Progress:
    def __init__(self, total: int, enabled: bool | None) -> None:
        from tqdm import tqdm

        self.bar = tqdm(total=total, desc="run", unit="ep", dynamic_ncols=True, smoothing=0.1,
                        disable=(not sys.stderr.isatty()) if enabled is None else not enabled)
        self.failed = self.calls = self.tokens = self.errors = 0
        self.total, self.done = total, 0
        #: Without a bar (output not a terminal), a plain progress line at least every LINE_EVERY seconds.
        self.lines = bool(self.bar.disable) and enabled is not False and total > 0
        self.t0 = self.last = time.perf_counter()

    LINE_EVERY = 10.0

    def tick(self, *, force: bool = False) -> None:
        """Print the plain progress line if it is due (no-op with a bar)."""
        now = time.perf_counter()
        if self.lines and (force or now - self.last >= self.LINE_EVERY):
            self.last = now
            err = f", {self.errors} errors" if self.errors else ""
            print(f"progress: {self.done}/{self.total} episodes, {self.calls} LLM calls, {self.failed} failed{err}, "
                  f"{now - self.t0:.0f} s", file=sys.stderr, flush=True)

    def update(self, result: EpisodeRecord | None) -> None:
        if result is None:
            self.errors += 1
        else:
            stats = result.stats
            self.failed += int(result.failed)
            self.calls += int(stats.get("calls") or 0)
            self.tokens += int(stats.get("prompt_tokens") or 0) + int(stats.get("completion_tokens") or 0)
        post = {"fail": self.failed, "calls": self.calls, "tok": self.tokens}
        if self.errors:
            post["err"] = self.errors
        self.bar.set_postfix(post, refresh=False)
        self.bar.update(1)
        self.done += 1
        self.tick()

    def close(self) -> None:
        if self.done:
            self.tick(force=True)
        self.bar.close()


def run_experiment(
    experiment: Experiment | str | Path,
    *,
    out: str | Path | None = None,
    workers: int | None = None,
    executor: Executor = "process",
    ray_address: str | None = None,
    full: bool = False,
    progress: bool | None = None,
    report: bool = False,
    log: Callable[[str], None] | None = None,
    argv: Sequence[str] | None = None,
    env: dict[str, str] | None = None,
) -> RunSummary:
    """Run (or resume) an experiment; returns what was done.

    ``experiment`` is an :class:`Experiment` or a path to an experiment file.
    ``out`` overrides the file's output folder. Raises :class:`InputError` for a
    bad file or a strategy whose options changed under the same name (before
    anything is written). Ctrl-C returns with ``interrupted=True``.
    """
    t_start = time.perf_counter()
    source: str | None = None
    if not isinstance(experiment, Experiment):
        source = str(experiment)
        experiment = load_experiment(experiment)
    exp = experiment
    outdir = Path(out) if out is not None else exp.out
    say = log or (lambda msg: print(msg, file=sys.stderr))
    if workers is None:
        from ..bench import default_workers

        workers = default_workers()
    if workers == 1 and executor == "process":
        executor = "inline"

    plan = resolve_plan(exp, full=full, env=env)
    worlds = build_worlds(exp)
    policy_seed = exp.seed if exp.seed is not None else exp.worlds.seed
    known = {w.wid for w in worlds}
    for ps in plan.strategies:
        missing = sorted((ps.subset or frozenset()) - known)
        if missing:
            raise InputError(f"strategy {ps.name!r}: fallback.subset names world {missing[0]!r}, "
                             "which is not among the experiment's worlds", source)

    # Everything is validated before the store is touched.
    store = Store(outdir)
    try:
        idents = {ps.name: (ps.spec.fingerprint(), ps.spec.options()) for ps in plan.strategies}
        for name, (fingerprint, options) in idents.items():
            store.check_strategy(name, fingerprint, options)
        store.register_worlds((w.wid, w.data) for w in worlds)
        for ps in plan.strategies:
            fingerprint, options = idents[ps.name]
            store.register_strategy(
                name=ps.name, fingerprint=fingerprint, policy=ps.spec.policy, options=options,
                configured=ps.configured.model_dump(exclude_none=True), model_used=ps.model_used,
                fallback=ps.fallback, note=ps.note, position=ps.position, world_limit=ps.worlds,
                skipped=ps.skipped,
            )
        done = store.done_keys()
        cpu_jobs: list[CpuJob] = []
        llm_jobs: list[tuple[WorldRef, StrategySpec, int, int]] = []
        planned = skipped = 0
        planned_keys: list[tuple[str, str, int]] = []
        active = [ps for ps in plan.strategies if not ps.skipped]
        cpu = [ps for ps in active if not ps.is_llm]
        llm = [ps for ps in active if ps.is_llm]
        steps_cpu = exp.record_steps == "all"
        for pos, w in enumerate(worlds):
            for trial in range(exp.trials):
                seed = episode_seed(policy_seed, w.index, trial)
                todo: list[tuple[str, int, int]] = []
                for ps in cpu + llm:
                    if ps.worlds is not None and pos >= ps.worlds:
                        continue
                    if ps.subset is not None and w.wid not in ps.subset:
                        continue
                    planned += 1
                    key = (w.wid, ps.name, trial)
                    planned_keys.append(key)
                    if key in done:
                        if done[key] is not None and done[key] != seed:
                            raise InputError(
                                f"episode {w.wid}/{ps.name}/trial {trial} was run with another policy seed; "
                                "use a new out folder", outdir)
                        skipped += 1
                        continue
                    if ps.is_llm:
                        llm_jobs.append((w, ps.spec, trial, seed))
                    else:
                        todo.append((ps.name, trial, seed))
                if todo:
                    cpu_jobs.append((w.data, w.index, todo, [ps.spec.model_dump_json() for ps in cpu], steps_cpu))
        # LLM jobs world by world, so a partial run has whole worlds for every LLM row.
        n_pending = sum(len(j[2]) for j in cpu_jobs) + len(llm_jobs)
        for ps in plan.strategies:
            if ps.note:
                say(f"note: {ps.name}: {ps.note}")
        by_limit: dict[str, list[str]] = {}
        for ps in active:
            ids = [w.wid for pos, w in enumerate(worlds) if (ps.worlds is None or pos < ps.worlds)
                   and (ps.subset is None or w.wid in ps.subset)]
            if len(ids) < len(worlds):
                what = (f"the first {len(ids)}" if ps.subset is None else ", ".join(ids[:10])
                        + (" ..." if len(ids) > 10 else ""))
                by_limit.setdefault(f"{what} ({len(ids)} of {len(worlds)} worlds)", []).append(repr(ps.name))
        for what, names in by_limit.items():
            say(f"note: subset: {', '.join(names)} run on {what}" + ("" if full else "; --full runs all"))
        say(f"{outdir}: {planned} episodes planned, {skipped} already stored, {n_pending} to run "
            f"({len(worlds)} worlds x {len(active)} strategies x {exp.trials} trial(s); executor {executor}, "
            f"{workers} worker(s))")
        notes = [f"{ps.name}: {ps.note}" for ps in plan.strategies if ps.note]
        run_id = store.start_run(
            experiment_file=source, experiment_hash=experiment_hash(exp), experiment_json=exp.model_dump_json(),
            argv=list(argv if argv is not None else sys.argv), executor=executor, workers=workers, full=full,
            notes=notes,
        )
        summary = RunSummary(outdir, planned, skipped, 0, plan=plan)
        try:
            _drive(store, run_id, cpu_jobs, llm_jobs, exp, outdir, workers, executor, ray_address,
                   n_pending, progress, summary)
        finally:
            store.end_run(run_id, summary.status)
        summary.seconds = time.perf_counter() - t_start
        stored = store.stored(planned_keys)  # read back: a concurrent run may have written some
        by_others = stored - summary.skipped - summary.written
        say(f"{summary.status}: {summary.written} episodes written in {summary.seconds:.1f}s "
            f"({stored} of {summary.planned} stored" + (f", {by_others} by another run meanwhile)" if by_others > 0
                                                        else ")")
            + (f", {len(summary.errors)} errors (first: {mask_text(summary.errors[0])})" if summary.errors else ""))
        if summary.interrupted:
            say("interrupted: finished episodes are kept; run the same command again to resume")
    finally:
        store.close()
    if report and not summary.interrupted:
        from ..report import write_report

        paths = write_report(outdir)
        say(f"report: {paths['md']} and {paths['html']}")
        print(paths["text"], flush=True)
    return summary


def _drive(store: Store, run_id: int, cpu_jobs: list[CpuJob],
           llm_jobs: list[tuple[WorldRef, StrategySpec, int, int]], exp: Experiment, outdir: Path,
           workers: int, executor: Executor, ray_address: str | None, total: int,
           progress: bool | None, summary: RunSummary) -> None:
    results: queue.Queue[TaskOutcome] = queue.Queue()
    stop = threading.Event()
    remaining = total
    bar = _Progress(total, progress)
    cleanup: list[Callable[[], None]] = []
    inline_jobs: list[CpuJob] = []

    # --- CPU work
    if cpu_jobs:
        if executor == "inline":
            inline_jobs = list(cpu_jobs)
        elif executor == "process":
            from concurrent.futures import ProcessPoolExecutor

            pool = ProcessPoolExecutor(max_workers=workers, initializer=_worker_init)

            def _done(fut: Any, *, n: int) -> None:
                if fut.cancelled():
                    return
                exc = fut.exception()
                if exc is not None:
                    results.put(TaskFailed(f"{type(exc).__name__}: {exc}", n))
                    return
                for outcome in fut.result():
                    results.put(outcome)

            for job in cpu_jobs:
                fut = pool.submit(run_cpu_task, job)
                fut.add_done_callback(functools.partial(_done, n=len(job[2])))

            def _stop_pool() -> None:
                procs = list(getattr(pool, "_processes", {}).values())
                pool.shutdown(wait=False, cancel_futures=True)
                for p in procs:
                    if p.is_alive():
                        p.terminate()

            cleanup.append(_stop_pool)
        elif executor == "ray":
            _start_ray_tasks(cpu_jobs, workers, ray_address, results, stop, cleanup)
        else:
            raise InputError(f"unknown executor {executor!r}")

    # --- LLM work (threads of this process)
    if llm_jobs:
        from ..runtime import Runtime

        cache = exp.llm_cache if exp.llm_cache is not None else outdir / "llm-cache.sqlite"
        runtime = Runtime(cache_path=Path(cache), records_dir=outdir / "llm-records")
        jobs_q: queue.Queue[tuple[WorldRef, StrategySpec, int, int]] = queue.Queue()
        for j in llm_jobs:
            jobs_q.put(j)

        def _llm_worker() -> None:
            from .. import run_strategy

            while not stop.is_set():
                try:
                    w, spec, trial, seed = jobs_q.get_nowait()
                except queue.Empty:
                    return
                sc = Scenario.from_dict(w.data, name=w.wid)
                t0 = time.perf_counter()
                outcome: TaskOutcome
                try:
                    res = run_strategy(sc, spec, seed=seed, trial=trial, record_steps=exp.record_steps != "none",
                                       runtime=runtime)
                    outcome = EpisodeDone(EpisodeRecord.from_result(res, trial=trial, seed=seed,
                                                                    wall_s=time.perf_counter() - t0))
                except InputError as exc:  # misconfiguration (bad key, unknown model): stops the run
                    outcome = EpisodeFailed(spec.display_name, trial, seed, w.wid, str(exc), fatal=True,
                                            wall_s=time.perf_counter() - t0)
                except Exception as exc:
                    outcome = EpisodeFailed(spec.display_name, trial, seed, w.wid, f"{type(exc).__name__}: {exc}",
                                            wall_s=time.perf_counter() - t0)
                if not stop.is_set():
                    results.put(outcome)

        n_threads = min(exp.llm_concurrency, len(llm_jobs))
        for _ in range(n_threads):
            threading.Thread(target=_llm_worker, daemon=True, name="goalassign-llm").start()

    def _handle(outcome: TaskOutcome) -> None:
        nonlocal remaining
        if isinstance(outcome, TaskFailed):
            # A whole CPU task died (a worker crashed): its episodes stay pending.
            summary.errors.append(outcome.error)
            remaining -= outcome.episodes
            for _ in range(outcome.episodes):
                bar.update(None)
            return
        remaining -= 1
        if isinstance(outcome, EpisodeFailed):
            if outcome.fatal:
                summary.errors.append(outcome.error)
                raise InputError(f"strategy {outcome.name!r}: {outcome.error}")
            summary.errors.append(f"{outcome.world}/{outcome.name}: {outcome.error}")
            bar.update(None)
            return
        rec = outcome.record
        if store.add_episode(rec, run_id=run_id):
            summary.written += 1
            summary.per_strategy[rec.strategy] = summary.per_strategy.get(rec.strategy, 0) + 1
        bar.update(rec)

    cleaned = False

    def _cleanup() -> None:
        nonlocal cleaned
        if not cleaned:
            cleaned = True
            stop.set()
            for fn in cleanup:
                fn()

    def _keep_finished() -> None:
        """Stop the workers and commit the episodes that finished before the stop."""
        _cleanup()
        while True:
            try:
                outcome = results.get_nowait()
            except queue.Empty:
                break
            if isinstance(outcome, EpisodeDone):
                _handle(outcome)

    # Ctrl-C sets a flag that the loop checks between episodes, so an interrupt never lands inside
    # a store write; a second Ctrl-C raises KeyboardInterrupt at once.
    interrupted = threading.Event()
    previous: Any = None
    if threading.current_thread() is threading.main_thread():
        def _on_sigint(signum: int, frame: Any) -> None:
            if interrupted.is_set():
                raise KeyboardInterrupt
            interrupted.set()

        previous = signal.signal(signal.SIGINT, _on_sigint)
    try:
        while remaining > 0 and not interrupted.is_set():
            if inline_jobs:
                for outcome in run_cpu_task(inline_jobs.pop(0)):
                    _handle(outcome)
                continue
            try:
                outcome = results.get(timeout=0.25)
            except queue.Empty:
                bar.tick()
                continue
            _handle(outcome)
        if interrupted.is_set():
            raise KeyboardInterrupt
    except KeyboardInterrupt:
        summary.interrupted = True
        _keep_finished()
    except InputError:  # a fatal LLM misconfiguration: keep the other episodes that finished, then stop
        _keep_finished()
        raise
    finally:
        _cleanup()
        if previous is not None:
            signal.signal(signal.SIGINT, previous)
        bar.close()


def _start_ray_tasks(cpu_jobs: list[CpuJob], workers: int, address: str | None,
                     results: queue.Queue[TaskOutcome], stop: threading.Event,
                     cleanup: list[Callable[[], None]]) -> None:
    try:
        import ray
    except ImportError:
        raise InputError("--executor ray needs Ray: pip install 'goalassign[ray]'") from None
    if not ray.is_initialized():
        address = address or os.environ.get("RAY_ADDRESS") or None
        if address:
            ray.init(address=address, log_to_driver=False)
        else:
            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
    remote = ray.remote(num_cpus=1)(run_cpu_task)
    refs = [remote.remote(job) for job in cpu_jobs]
    sizes = {ref: len(job[2]) for ref, job in zip(refs, cpu_jobs, strict=True)}

    def _collect() -> None:
        pending = list(refs)
        while pending and not stop.is_set():
            ready, pending = ray.wait(pending, num_returns=1, timeout=0.5)
            for ref in ready:
                try:
                    for outcome in ray.get(ref):
                        results.put(outcome)
                except Exception as exc:
                    results.put(TaskFailed(f"{type(exc).__name__}: {exc}", sizes[ref]))

    thread = threading.Thread(target=_collect, daemon=True, name="goalassign-ray")
    thread.start()

    def _cancel() -> None:
        stop.set()
        for ref in refs:
            with contextlib.suppress(Exception):
                ray.cancel(ref, force=True)

    cleanup.append(_cancel)
