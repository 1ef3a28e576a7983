"""Run an experiment into its results store, resumably and in parallel.

The driver process alone writes the store. Work goes out as:

* CPU-bound strategies: one task per (world, trial) running every pending
  classical strategy on that world (distances computed once), in a process
  pool (``executor="process"``), as Ray tasks (``executor="ray"``) or inline
  (``workers=1``). Tasks get the scenario as a plain dict and rebuild it.
* LLM strategies: one episode per task, ``llm_concurrency`` of them at once,
  in daemon threads of the driver or, with ``executor="ray"``, as Ray tasks
  that reserve no CPU (each LLM policy parallelises the agents of a step
  itself); all share one call cache (SQLite, safe across processes).

Both go through :mod:`goalassign.experiment.executors` (``submit / poll / stop``)
and one driver loop (:func:`~goalassign.experiment.executors.drive`); workers
hand back :data:`~goalassign.records.TaskOutcome` values.

Finished episodes are committed one by one; a re-run skips them. Ctrl-C stops
cleanly: running CPU tasks are abandoned, finished ones are kept.

The phases of :func:`run_experiment`, one function each: check the plan
(:func:`_check_subsets`), register worlds and strategies (:func:`_register`),
plan the episodes (:func:`plan_episodes`, what the store has is skipped), say
what will run (:func:`_announce`), start the executors and store each outcome
as it arrives (:func:`_execute`, :func:`_drive`, :class:`_Recorder`, progress
in :class:`_Progress`), and finish (:func:`finished_lines`, the report).
"""

from __future__ import annotations

import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError
from ..generate import GenerationError, generate_one
from ..records import EpisodeDone, EpisodeFailed, EpisodeRecord, TaskFailed, TaskOutcome
from ..redact import mask_text
from ..runtime import CallCounter, Runtime
from ..spec import StrategySpec
from ..vocab import ExecutorName
from ..world import Scenario
from .config import (
    Experiment,
    Plan,
    PlannedStrategy,
    Worlds,
    experiment_hash,
    load_experiment,
    load_world_file,
    problem_worlds,
    resolve_plan,
)
from .executors import (
    Done,
    InlineExecutor,
    Lost,
    ProcessExecutor,
    RayExecutor,
    ThreadExecutor,
    check_ray,
    drain,
    drive,
)
from .executors import Executor as TaskExecutor
from .store import Store, store_path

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
    return world_refs(exp.worlds)


def world_refs(w: Worlds) -> list[WorldRef]:
    """The worlds a ``worlds:`` section names, in order, as scenario dicts (subset and first applied)."""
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
    if w.problems is not None:
        for i, (wid, sc) in enumerate(problem_worlds(w.problems)):
            refs.append(WorldRef(wid, i, {**sc.to_dict(), "name": wid}))
        return _chosen(refs, w, "worlds.problems")
    assert w.dir is not None
    if not w.dir.is_dir():
        raise InputError("worlds.dir: no such folder", w.dir)
    files = sorted(p for p in w.dir.iterdir() if p.suffix.lower() in (".yaml", ".yml", ".json"))
    if not files:
        raise InputError("worlds.dir: no .yaml/.yml/.json scenario files", w.dir)
    stems: dict[str, Path] = {}
    for p in files:
        if p.stem in stems:
            raise InputError(f"worlds.dir: {stems[p.stem].name} and {p.name} are both world {p.stem!r} "
                             "(a world's id is its file name without the suffix); keep one", w.dir)
        stems[p.stem] = p
    for i, p in enumerate(files):
        sc = load_world_file(p)  # a scenario, or a LoRR problem .json with its task list
        d = sc.to_dict()
        d["name"] = p.stem
        refs.append(WorldRef(p.stem, i, d))
    return _chosen(refs, w, str(w.dir))


def _chosen(refs: list[WorldRef], w: Worlds, where: str) -> list[WorldRef]:
    """``refs`` after ``worlds.subset`` and ``worlds.first``."""
    if w.subset is not None:
        known = {r.wid for r in refs}
        missing = [s for s in w.subset if s not in known]
        if missing:
            raise InputError(f"worlds.subset: no scenario {missing[0]!r} in {where}")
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
    from ..execution.run import run_strategy, shared_distances

    data, _index, todo, spec_json, record_steps = job
    sc = Scenario.from_dict(data, name=data.get("name", ""))
    specs = {s.display_name: s for s in (StrategySpec.model_validate_json(j) for j in spec_json)}
    dist = shared_distances(sc, specs.values())
    out: list[TaskOutcome] = []
    for name, trial, seed in todo:
        t0 = time.perf_counter()
        try:
            res = run_strategy(sc, specs[name], seed=seed, trial=trial, distances=dist, record_steps=record_steps)
            out.append(EpisodeDone(replace(res, wall_s=time.perf_counter() - t0)))
        except Exception as exc:  # reported by the driver; the episode stays pending
            out.append(EpisodeFailed(name, trial, seed, sc.name, f"{type(exc).__name__}: {exc}",
                                     wall_s=time.perf_counter() - t0))
    return out


#: One LLM episode: ``(scenario dict, world id, strategy JSON, trial, seed, record steps, runtime)``.
LlmJob = tuple[dict[str, Any], str, str, int, int, bool, Runtime]


def run_llm_task(job: LlmJob) -> list[TaskOutcome]:
    """One LLM episode (in a driver thread or a Ray task): its outcome, ``fatal`` for a
    misconfiguration (bad key, unknown model) that stops the run."""
    from ..execution import run_strategy

    data, wid, spec_json, trial, seed, record_steps, runtime = job
    spec = StrategySpec.model_validate_json(spec_json)
    sc = Scenario.from_dict(data, name=wid)
    t0 = time.perf_counter()
    try:
        res = run_strategy(sc, spec, seed=seed, trial=trial, record_steps=record_steps, runtime=runtime)
        return [EpisodeDone(replace(res, wall_s=time.perf_counter() - t0))]
    except InputError as exc:
        return [EpisodeFailed(spec.display_name, trial, seed, wid, str(exc), fatal=True,
                              wall_s=time.perf_counter() - t0)]
    except Exception as exc:
        return [EpisodeFailed(spec.display_name, trial, seed, wid, f"{type(exc).__name__}: {exc}",
                              wall_s=time.perf_counter() - t0)]


# ----------------------------------------------------------------- plan: the episodes of a run

#: An episode's key in the store: ``(world id, strategy name, trial)``.
EpisodeKey = tuple[str, str, int]


@dataclass(frozen=True)
class LlmEpisode:
    """One pending LLM episode: its world, its strategy, the trial and the policy seed."""

    world: WorldRef
    spec: StrategySpec
    trial: int
    seed: int

    def job(self, record_steps: bool, runtime: Runtime) -> LlmJob:
        """The task :func:`run_llm_task` runs for this episode."""
        return (self.world.data, self.world.wid, self.spec.model_dump_json(), self.trial, self.seed,
                record_steps, runtime)


@dataclass(frozen=True)
class EpisodePlan:
    """The episodes of one run: every planned key, how many the store already had, and the work left.

    CPU work is one task per (world, trial) with that world's pending classical
    episodes; LLM episodes come world by world, so that a partial run has whole worlds
    for every LLM row.
    """

    keys: tuple[EpisodeKey, ...]
    skipped: int
    cpu_jobs: tuple[CpuJob, ...]
    llm_jobs: tuple[LlmEpisode, ...]

    @property
    def planned(self) -> int:
        return len(self.keys)

    @property
    def pending(self) -> int:
        """Episodes to run: those of the CPU tasks plus the LLM episodes."""
        return sum(len(job[2]) for job in self.cpu_jobs) + len(self.llm_jobs)


def runs_on(ps: PlannedStrategy, pos: int, wid: str) -> bool:
    """Whether strategy ``ps`` runs on world ``wid``, at position ``pos`` of the experiment's worlds."""
    return (ps.worlds is None or pos < ps.worlds) and (ps.subset is None or wid in ps.subset)


def active_strategies(plan: Plan) -> list[PlannedStrategy]:
    """The strategies that run (not skipped), in the plan's order."""
    return [ps for ps in plan.strategies if not ps.skipped]


def _already_stored(key: EpisodeKey, seed: int, done: dict[EpisodeKey, int | None], outdir: Path) -> bool:
    """Whether the store has episode ``key``; :class:`InputError` if it was run with another policy seed."""
    if key not in done:
        return False
    if done[key] is not None and done[key] != seed:
        wid, name, trial = key
        raise InputError(f"episode {wid}/{name}/trial {trial} was run with another policy seed; "
                         "use a new out folder", outdir)
    return True


def plan_episodes(exp: Experiment, active: Sequence[PlannedStrategy], worlds: Sequence[WorldRef],
                  done: dict[EpisodeKey, int | None], outdir: Path) -> EpisodePlan:
    """Every episode of ``active`` on ``worlds`` x trials; those in ``done`` (the store's keys and seeds) are skipped.

    Raises :class:`InputError` for a stored episode whose policy seed differs (``outdir`` names the store).
    """
    policy_seed = exp.seed if exp.seed is not None else exp.worlds.seed
    cpu = [ps for ps in active if not ps.is_llm]
    llm = [ps for ps in active if ps.is_llm]
    steps_cpu = exp.record_steps == "all"
    keys: list[EpisodeKey] = []
    cpu_jobs: list[CpuJob] = []
    llm_jobs: list[LlmEpisode] = []
    skipped = 0
    for pos, w in enumerate(worlds):
        for trial in range(exp.trials):
            seed = episode_seed(policy_seed, w.index, trial)
            todo: list[tuple[str, int, int]] = []
            for ps in cpu + llm:
                if not runs_on(ps, pos, w.wid):
                    continue
                key = (w.wid, ps.name, trial)
                keys.append(key)
                if _already_stored(key, seed, done, outdir):
                    skipped += 1
                elif ps.is_llm:
                    llm_jobs.append(LlmEpisode(w, ps.spec, trial, seed))
                else:
                    todo.append((ps.name, trial, seed))
            if todo:
                cpu_jobs.append((w.data, w.index, todo, [ps.spec.model_dump_json() for ps in cpu], steps_cpu))
    return EpisodePlan(tuple(keys), skipped, tuple(cpu_jobs), tuple(llm_jobs))


# ----------------------------------------------------------------- preflight: what is decided before any work
#
# Everything a run can know before its first episode is checked here, before the plan is printed
# and before the store is opened for writing: a refused run leaves no results.sqlite behind, and
# an existing store is only read (a refused resume changes no byte of it).

#: A strategy's identity in the store: its fingerprint and options (``StrategySpec.fingerprint`` / ``options``).
Identity = tuple[str, dict[str, Any]]

#: The first bytes of every GGUF model file (llama.cpp's format).
GGUF_MAGIC = b"GGUF"


def _identities(plan: Plan) -> dict[str, Identity]:
    """Every strategy's fingerprint and options (a template file is read here: a missing one is refused now)."""
    out: dict[str, Identity] = {}
    for ps in plan.strategies:
        try:
            out[ps.name] = (ps.spec.fingerprint(), ps.spec.options())
        except InputError as exc:
            raise InputError(f"strategy {ps.name!r}: {exc}") from None
    return out


def _check_events(plan: Plan, worlds: Sequence[WorldRef], source: str | None) -> None:
    """:class:`InputError` for a world with events that a strategy would run under an execution that cannot
    change the world (static, mapf, ...): the same rule :func:`goalassign.execution.run_episode` applies."""
    from ..execution.models import REGISTRY

    able = " or ".join(repr(name) for name, model in REGISTRY.items() if model.changing_worlds)
    for ps in active_strategies(plan):
        if ps.spec.horizon is not None:  # a task pool needs a task list (goalassign.execution.run_task_pool)
            for pos, w in enumerate(worlds):
                if runs_on(ps, pos, w.wid) and not (w.data.get("meta") or {}).get("lifelong"):
                    raise InputError(f"strategy {ps.name!r} runs a task pool (horizon), but world {w.wid!r} has "
                                     "no task list (meta.lifelong); give LoRR problems (worlds.problems) or leave "
                                     "the world out", source)
        execution = ps.spec.resolved_execution()
        if REGISTRY[execution].changing_worlds:
            continue
        for pos, w in enumerate(worlds):
            if runs_on(ps, pos, w.wid) and w.data.get("events"):
                raise InputError(f"strategy {ps.name!r} runs under execution {execution!r}, but world {w.wid!r} "
                                 f"changes during the episode (events), which only execution {able} runs; "
                                 "change the strategy's execution or leave the world out", source)


def _planned(plan: Plan, worlds: Sequence[WorldRef]) -> list[PlannedStrategy]:
    """The active LLM strategies that run on at least one of ``worlds``."""
    return [ps for ps in active_strategies(plan)
            if ps.is_llm and any(runs_on(ps, pos, w.wid) for pos, w in enumerate(worlds))]


def check_model_file(path: str | Path) -> None:
    """:class:`InputError` unless ``path`` is a readable GGUF file (llama.cpp's model format)."""
    p = Path(path)
    if not p.is_file():
        raise InputError("no such model file" if not p.exists() else "the model path is not a file", p)
    try:
        with p.open("rb") as fh:
            head = fh.read(len(GGUF_MAGIC))
    except OSError as exc:
        raise InputError(f"cannot read the model file: {exc.strerror or exc}", p) from None
    if head != GGUF_MAGIC:
        raise InputError("not a GGUF model file (llama-cpp loads GGUF files only)", p)


def _check_llm_row(ps: PlannedStrategy) -> None:
    """One LLM row's template, options and model file, as its policy would check them at its first episode."""
    from ..llm.backends import capabilities, default_model_path, resolve_backend
    from ..policies import make_policy

    # The policy checks its template, decoding and an image for a text-only backend when it is made.
    make_policy(ps.spec, Runtime(use_cache=False)).close()
    if capabilities(resolve_backend(ps.spec.backend, ps.spec.base_url)).local:
        check_model_file(ps.spec.model_path or default_model_path())


def endpoint_address(base_url: str) -> tuple[str, int, bool]:
    """``(host, port, https)`` of an OpenAI-compatible ``base_url``; :class:`InputError` for one that is not an
    http(s) URL with a host and a port in 1..65535."""
    import httpx

    try:
        url = httpx.URL(base_url)
    except httpx.InvalidURL as exc:
        raise InputError(f"base_url is not a URL: {exc}") from None
    if url.scheme not in ("http", "https") or not url.host:
        raise InputError(f"base_url {mask_text(base_url)!r} is not an http:// or https:// URL with a host")
    port = url.port if url.port is not None else (443 if url.scheme == "https" else 80)
    if not 1 <= port <= 65535:
        raise InputError(f"base_url {mask_text(base_url)!r}: port {port} is not in 1..65535")
    return url.host, port, url.scheme == "https"


def check_endpoint(base_url: str, timeout: float) -> None:
    """:class:`InputError` if nothing listens at ``base_url``'s host and port (one TCP connection, closed at
    once, waiting at most ``timeout`` seconds); an endpoint reached through a proxy is not probed."""
    import socket
    import urllib.request

    host, port, https = endpoint_address(base_url)
    if urllib.request.getproxies().get("https" if https else "http") and not urllib.request.proxy_bypass(host):
        return  # the SDK goes through the proxy: the proxy, not this machine, reaches the endpoint
    try:
        socket.create_connection((host, port), timeout=timeout).close()
    except OSError as exc:
        why = exc.strerror or str(exc) or type(exc).__name__
        raise InputError(f"cannot reach the endpoint {mask_text(base_url)}: {why}") from None


def _check_endpoints(rows: Sequence[PlannedStrategy], episodes: EpisodePlan) -> None:
    """Every remote LLM row with episodes to run: its endpoint answers a TCP connection."""
    import os

    from ..llm.backends import capabilities, resolve_backend

    pending = {ep.spec.display_name for ep in episodes.llm_jobs}
    for ps in rows:
        spec = ps.spec
        if ps.name not in pending or capabilities(resolve_backend(spec.backend, spec.base_url)).local:
            continue
        url = spec.base_url or os.environ.get("OPENAI_BASE_URL") or "https://api.openai.com/v1"
        try:
            check_endpoint(url, min(spec.resolved_timeout(), 10.0))
        except InputError as exc:
            raise InputError(f"strategy {ps.name!r}: {exc}") from None


def cache_path(exp: Experiment, outdir: Path) -> Path:
    """The LLM answer cache of a run: the experiment's ``llm_cache``, else ``OUTDIR/llm-cache.sqlite``."""
    return Path(exp.llm_cache) if exp.llm_cache is not None else outdir / "llm-cache.sqlite"


def check_cache(path: Path) -> None:
    """:class:`InputError` (nothing written) unless ``path`` is an answer cache or can become one.

    An existing file is opened as the cache (which refuses anything else untouched); a new one needs its
    nearest existing folder to be a folder this process may write in.
    """
    import os

    from ..llm.cache import Cache

    if path.exists():
        Cache(path).close()
        return
    parent = path.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():
        raise InputError("llm_cache: not under a folder (a regular file is in its path)", path)
    if not os.access(parent, os.W_OK | os.X_OK):
        raise InputError(f"llm_cache: cannot create the cache, {parent} is not writable", path)


def _stored_keys(outdir: Path, idents: dict[str, Identity], worlds: Sequence[WorldRef]) -> dict[EpisodeKey, int | None]:
    """The episodes the store in ``outdir`` already has (none for a new store), read-only: a damaged or
    foreign store, a strategy with other options and a world with other contents are refused untouched."""
    path = store_path(outdir)
    if not path.exists() or (path.is_file() and path.stat().st_size == 0):
        return {}
    with Store(outdir, create=False, readonly=True) as store:
        for name, (fingerprint, options) in idents.items():
            store.check_strategy(name, fingerprint, options)
        store.check_worlds((w.wid, w.data) for w in worlds)
        return store.done_keys()


def _preflight(exp: Experiment, plan: Plan, worlds: Sequence[WorldRef], settings: RunSettings,
               source: str | None) -> dict[str, Identity]:
    """Check everything that can be decided before work (see the section's comment); returns the identities."""
    _check_subsets(plan, worlds, source)
    _check_events(plan, worlds, source)
    idents = _identities(plan)
    rows = _planned(plan, worlds)
    for ps in rows:
        try:
            _check_llm_row(ps)
        except InputError as exc:
            raise InputError(f"strategy {ps.name!r}: {exc}") from None
    if settings.executor == "ray":
        check_ray(settings.ray_address)
    done = _stored_keys(settings.outdir, idents, worlds)
    episodes = plan_episodes(exp, active_strategies(plan), worlds, done, settings.outdir)  # other seeds: refused
    _check_endpoints(rows, episodes)
    if episodes.llm_jobs:
        check_cache(cache_path(exp, settings.outdir))
    return idents


# ----------------------------------------------------------------- run: check, register, announce, drive, finish


@dataclass(frozen=True)
class RunSettings:
    """How this call runs the experiment: the results folder, the executor and its workers, the options."""

    outdir: Path
    executor: Executor
    workers: int
    ray_address: str | None
    full: bool
    progress: bool | None


def _settings(exp: Experiment, *, out: str | Path | None, workers: int | None, executor: Executor,
              ray_address: str | None, full: bool, progress: bool | None) -> RunSettings:
    """The call's settings after defaults: ``out`` or the file's folder, the machine's cores, inline for one worker."""
    outdir = Path(out) if out is not None else exp.out
    if workers is None:
        from ..bench import default_workers

        workers = default_workers()
    if workers == 1 and executor == "process":
        executor = "inline"
    return RunSettings(outdir, executor, workers, ray_address, full, progress)


def _check_subsets(plan: Plan, worlds: Sequence[WorldRef], source: str | None) -> None:
    """:class:`InputError` if a strategy's ``fallback.subset`` names a world the experiment does not have."""
    known = {w.wid for w in worlds}
    for ps in plan.strategies:
        missing = sorted((ps.subset or frozenset()) - known)
        if missing:
            raise InputError(f"strategy {ps.name!r}: fallback.subset names world {missing[0]!r}, "
                             "which is not among the experiment's worlds", source)


def _register(store: Store, plan: Plan, worlds: Sequence[WorldRef], idents: dict[str, Identity]) -> None:
    """Check every strategy against the store (same name, same options), then record the worlds and strategies."""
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


def subset_notes(active: Sequence[PlannedStrategy], worlds: Sequence[WorldRef], full: bool) -> list[str]:
    """One ``note: subset:`` line per world selection that some strategies run on instead of every world."""
    by_limit: dict[str, list[str]] = {}
    for ps in active:
        ids = [w.wid for pos, w in enumerate(worlds) if runs_on(ps, pos, w.wid)]
        if len(ids) < len(worlds):
            what = (f"the first {len(ids)}" if ps.subset is None else ", ".join(ids[:10])
                    + (" ..." if len(ids) > 10 else ""))
            by_limit.setdefault(f"{what} ({len(ids)} of {len(worlds)} worlds)", []).append(repr(ps.name))
    return [f"note: subset: {', '.join(names)} run on {what}" + ("" if full else "; --full runs all")
            for what, names in by_limit.items()]


def _announce(say: Callable[[str], None], exp: Experiment, plan: Plan, worlds: Sequence[WorldRef],
              episodes: EpisodePlan, settings: RunSettings) -> None:
    """Say the strategies' notes, the world subsets and what the run will do."""
    for ps in plan.strategies:
        if ps.note:
            say(f"note: {ps.name}: {ps.note}")
    active = active_strategies(plan)
    for line in subset_notes(active, worlds, settings.full):
        say(line)
    say(f"{settings.outdir}: {episodes.planned} episodes planned, {episodes.skipped} already stored, "
        f"{episodes.pending} to run ({len(worlds)} worlds x {len(active)} strategies x {exp.trials} trial(s); "
        f"executor {settings.executor}, {settings.workers} worker(s))")


def _execute(store: Store, exp: Experiment, plan: Plan, episodes: EpisodePlan, settings: RunSettings, *,
             source: str | None, argv: Sequence[str] | None) -> RunSummary:
    """Open a run in the store, drive its pending episodes, and close the run with its status."""
    notes = [f"{ps.name}: {ps.note}" for ps in plan.strategies if ps.note]
    run_id = store.start_run(
        experiment_file=source, experiment_hash=experiment_hash(exp), experiment_json=exp.model_dump_json(),
        argv=list(argv if argv is not None else sys.argv), executor=settings.executor, workers=settings.workers,
        full=settings.full, notes=notes,
    )
    summary = RunSummary(settings.outdir, episodes.planned, episodes.skipped, 0, plan=plan)
    try:
        _drive(store, run_id, episodes, exp, settings, summary)
    finally:
        store.end_run(run_id, summary.status)
    return summary


def finished_lines(summary: RunSummary, stored: int) -> list[str]:
    """The closing lines of a run, given how many of its planned episodes the store now holds (by any run)."""
    by_others = stored - summary.skipped - summary.written
    lines = [f"{summary.status}: {summary.written} episodes written in {summary.seconds:.1f}s "
             f"({stored} of {summary.planned} stored" + (f", {by_others} by another run meanwhile)" if by_others > 0
                                                         else ")")
             + (f", {len(summary.errors)} errors (first: {mask_text(summary.errors[0])})" if summary.errors else "")]
    if summary.interrupted:
        lines.append("interrupted: finished episodes are kept; run the same command again to resume")
    return lines


def _write_report(outdir: Path, say: Callable[[str], None]) -> None:
    """Write the report files and print the table."""
    from ..report import write_report

    paths = write_report(outdir)
    say(f"report: {paths['md']} and {paths['html']}")
    print(paths["text"], flush=True)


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
    say = log or (lambda msg: print(msg, file=sys.stderr))
    settings = _settings(exp, out=out, workers=workers, executor=executor, ray_address=ray_address, full=full,
                         progress=progress)
    plan = resolve_plan(exp, full=full, env=env)
    worlds = build_worlds(exp)
    # Everything is validated before the store is opened for writing.
    idents = _preflight(exp, plan, worlds, settings, source)
    store = Store(settings.outdir)
    try:
        _register(store, plan, worlds, idents)
        episodes = plan_episodes(exp, active_strategies(plan), worlds, store.done_keys(), settings.outdir)
        _announce(say, exp, plan, worlds, episodes, settings)
        summary = _execute(store, exp, plan, episodes, settings, source=source, argv=argv)
        summary.seconds = time.perf_counter() - t_start
        for line in finished_lines(summary, store.stored(episodes.keys)):  # a concurrent run may have written some
            say(line)
    finally:
        store.close()
    if report and not summary.interrupted:
        _write_report(settings.outdir, say)
    return summary


# ----------------------------------------------------------------- drive: start the executors, store each outcome


def _make_executor(kind: str, *, llm: bool, workers: int, ray_address: str | None,
                   llm_concurrency: int) -> TaskExecutor:
    """The executor of one kind of work: CPU tasks (``llm=False``) or LLM episodes.

    LLM episodes wait on a server: under Ray they reserve no CPU, ``llm_concurrency`` at
    once; otherwise they run in that many driver threads.
    """
    if kind == "ray":
        return RayExecutor(workers, ray_address, cpus=0.0 if llm else 1.0,
                           limit=llm_concurrency if llm else None)
    if llm:
        return ThreadExecutor(llm_concurrency)
    if kind == "inline":
        return InlineExecutor()
    if kind == "process":
        return ProcessExecutor(workers)
    raise InputError(f"unknown executor {kind!r}")


def _stop_all(executors: Sequence[TaskExecutor]) -> None:
    """Stop every executor (running CPU tasks are abandoned)."""
    for ex in executors:
        ex.stop()


class _Recorder:
    """Stores each outcome as it arrives and keeps the run's progress.

    Finished episodes go to the store (and the summary's counts), failed ones to the
    store's errors and the summary's; ``remaining`` counts the episodes still awaited.
    """

    def __init__(self, store: Store, run_id: int, summary: RunSummary, bar: _Progress, remaining: int) -> None:
        self.store, self.run_id, self.summary, self.bar = store, run_id, summary, bar
        self.remaining = remaining

    def handle(self, item: Done | Lost) -> None:
        """One finished task: each of its outcomes, or one lost task whose episodes stay pending."""
        if isinstance(item, Lost):  # a whole task died (a worker crashed): its episodes stay pending
            outcomes: list[TaskOutcome] = [TaskFailed(item.message, int(item.tag))]
        else:
            outcomes = item.value
        for outcome in outcomes:
            self.take(outcome)

    def take(self, outcome: TaskOutcome) -> None:
        """Record one outcome; a fatal episode failure raises :class:`InputError` (the run stops)."""
        if isinstance(outcome, TaskFailed):
            self._task_failed(outcome)
            return
        self.remaining -= 1
        if isinstance(outcome, EpisodeFailed):
            self._episode_failed(outcome)
            return
        rec = outcome.record
        if self.store.add_episode(rec, run_id=self.run_id):
            self.summary.written += 1
            self.summary.per_strategy[rec.strategy] = self.summary.per_strategy.get(rec.strategy, 0) + 1
        self.bar.update(rec)

    def _task_failed(self, outcome: TaskFailed) -> None:
        self.summary.errors.append(outcome.error)
        self.remaining -= outcome.episodes
        for _ in range(outcome.episodes):
            self.bar.update(None)

    def _episode_failed(self, outcome: EpisodeFailed) -> None:
        if outcome.fatal:
            self.summary.errors.append(outcome.error)
            raise InputError(f"strategy {outcome.name!r}: {outcome.error}")
        self.summary.errors.append(f"{outcome.world}/{outcome.name}: {outcome.error}")
        self.store.add_error(world=outcome.world, strategy=outcome.name, trial=outcome.trial, run_id=self.run_id,
                             error=outcome.error)
        self.bar.update(None)

    def keep_finished(self, executors: Sequence[TaskExecutor]) -> None:
        """Stop the workers and commit the episodes that finished before the stop."""
        _stop_all(executors)
        for item in drain(executors):
            if isinstance(item, Done):
                for outcome in item.value:
                    if isinstance(outcome, EpisodeDone):
                        self.take(outcome)


def _trap_sigint(interrupted: threading.Event) -> Any:
    """Make Ctrl-C set ``interrupted`` (main thread only); returns the handler it replaced, or None.

    The driver loop checks the flag between tasks, so an interrupt never lands inside a
    store write; a second Ctrl-C raises KeyboardInterrupt at once.
    """
    if threading.current_thread() is not threading.main_thread():
        return None

    def _on_sigint(signum: int, frame: Any) -> None:
        if interrupted.is_set():
            raise KeyboardInterrupt
        interrupted.set()

    return signal.signal(signal.SIGINT, _on_sigint)


def _start_executors(executors: list[TaskExecutor], episodes: EpisodePlan, exp: Experiment,
                     settings: RunSettings, calls: CallCounter | None = None) -> None:
    """Start the executors the pending work needs and submit it: the CPU tasks, then the LLM episodes.

    Each executor joins ``executors`` as soon as it exists, so that a failure later on still stops it.
    ``calls`` counts the LLM episodes' model calls as they happen (the progress line's).
    """
    def make(llm: bool) -> TaskExecutor:
        return _make_executor(settings.executor, llm=llm, workers=settings.workers,
                              ray_address=settings.ray_address, llm_concurrency=exp.llm_concurrency)

    if episodes.cpu_jobs:
        cpu = make(False)
        executors.append(cpu)
        for job in episodes.cpu_jobs:
            cpu.submit(run_cpu_task, job, len(job[2]))  # tag: the episodes a lost task leaves pending
    if episodes.llm_jobs:
        outdir = settings.outdir
        runtime = Runtime(cache_path=cache_path(exp, outdir), records_dir=outdir / "llm-records", calls=calls)
        llm = make(True)
        executors.append(llm)
        steps = exp.record_steps != "none"
        for episode in episodes.llm_jobs:
            llm.submit(run_llm_task, episode.job(steps, runtime), 1)


def _drive(store: Store, run_id: int, episodes: EpisodePlan, exp: Experiment, settings: RunSettings,
           summary: RunSummary) -> None:
    """Run the pending episodes and store each outcome as it arrives.

    Ctrl-C (or KeyboardInterrupt) keeps the episodes that finished and sets
    ``summary.interrupted``; a fatal LLM misconfiguration keeps them too, then raises.
    """
    bar = _Progress(episodes.pending, settings.progress)
    recorder = _Recorder(store, run_id, summary, bar, episodes.pending)
    executors: list[TaskExecutor] = []
    interrupted = threading.Event()
    previous = _trap_sigint(interrupted)
    try:
        _start_executors(executors, episodes, exp, settings, bar.live)
        drive(executors, recorder.handle, until=lambda: recorder.remaining <= 0 or interrupted.is_set(),
              idle=bar.tick)
        if interrupted.is_set():
            raise KeyboardInterrupt
    except KeyboardInterrupt:
        summary.interrupted = True
        recorder.keep_finished(executors)
    except InputError:  # a fatal LLM misconfiguration: keep the other episodes that finished, then stop
        recorder.keep_finished(executors)
        raise
    finally:
        _stop_all(executors)
        if previous is not None:
            signal.signal(signal.SIGINT, previous)
        bar.close()


# ----------------------------------------------------------------- progress


class _Progress:
    """The run's progress: a tqdm bar on a terminal, else a plain line every ``LINE_EVERY`` seconds (stderr).

    LLM calls are counted as they happen (:attr:`live`, the LLM episodes' runtime counter), so that
    neither shows a stall while an episode is still running; with Ray, whose tasks count in their own
    processes, they are counted at each episode's end (its stats).
    """

    def __init__(self, total: int, enabled: bool | None) -> None:
        from tqdm import tqdm

        self.bar = tqdm(total=total, desc="run", unit="ep", dynamic_ncols=True, smoothing=0.1,
                        disable=(not sys.stderr.isatty()) if enabled is None else not enabled)
        self.failed = self.calls = self.tokens = self.errors = 0
        self.total, self.done = total, 0
        #: Every model call of the run's LLM episodes, counted as it happens (in the driver's threads).
        self.live = CallCounter()
        #: Without a bar (output not a terminal), a plain progress line at least every LINE_EVERY seconds.
        self.lines = bool(self.bar.disable) and enabled is not False and total > 0
        self.t0 = self.last = time.perf_counter()
        self._shown = 0

    LINE_EVERY = 10.0

    @property
    def llm_calls(self) -> int:
        """The model calls so far: those counted live, or (Ray) those of the finished episodes' stats."""
        return max(self.calls, self.live.value)

    def tick(self, *, force: bool = False) -> None:
        """Print the plain progress line if it is due; with a bar, show new live calls in its postfix."""
        now = time.perf_counter()
        if self.lines and (force or now - self.last >= self.LINE_EVERY):
            self.last = now
            err = f", {self.errors} errors" if self.errors else ""
            print(f"progress: {self.done}/{self.total} episodes, {self.llm_calls} LLM calls, {self.failed} failed"
                  f"{err}, {now - self.t0:.0f} s", file=sys.stderr, flush=True)
        if not self.bar.disable and self.llm_calls != self._shown:
            self._postfix(refresh=True)

    def _postfix(self, refresh: bool) -> None:
        self._shown = self.llm_calls
        post = {"fail": self.failed, "calls": self._shown, "tok": self.tokens}
        if self.errors:
            post["err"] = self.errors
        self.bar.set_postfix(post, refresh=refresh)

    def update(self, result: EpisodeRecord | None) -> None:
        if result is None:
            self.errors += 1
        else:
            stats = result.stats
            self.failed += int(result.failed)
            self.calls += int(stats.get("calls") or 0)
            self.tokens += int(stats.get("prompt_tokens") or 0) + int(stats.get("completion_tokens") or 0)
        self._postfix(refresh=False)
        self.bar.update(1)
        self.done += 1
        self.tick()

    def close(self) -> None:
        if self.done:
            self.tick(force=True)
        self.bar.close()
