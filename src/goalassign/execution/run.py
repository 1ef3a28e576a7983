"""Running one episode: :func:`run_episode` (a policy and options) and :func:`run_strategy` (a spec).

Every episode goes the same way: the world (:class:`~goalassign.execution.loop.FixedWorld`, or a
:class:`~goalassign.execution.changes.ChangingWorld` when the scenario has events or the options a task
stream), the :class:`~goalassign.execution.episode.Episode` built once, the ranking at t = 0, then the
execution model of ``options.execution`` (:data:`goalassign.execution.models.REGISTRY`), then one
:class:`~goalassign.execution.result.EpisodeResult`.

Ranking is ``once`` (rank and resolve at t = 0 only; targets then stay fixed) or ``every-step``. Under
``once``, an agent whose target another agent claims first has lost it: with ``lost_target="stand"`` (the
reference code's rule, the default) it has no target from then on and stands still, so the run fails at the
step limit; with ``"walk"`` it keeps walking toward the claimed cell and may finish on another unclaimed goal
it steps on.

A strategy with ``horizon`` is a lifelong task-pool episode instead (:func:`run_task_pool`): the world's task
list (``meta.lifelong``, :mod:`goalassign.tasks`), the policy as its scheduler, :func:`goalassign.lifelong.run_lifelong`
for ``horizon`` steps, and the same :class:`~goalassign.records.EpisodeRecord`, with its numbers in the stats'
:class:`~goalassign.records.TaskPoolStats` part.

Policy ``lorr-greedy`` outside a task pool runs as ``greedy``: its rule, each agent in index order taking the
free goal of least cost, is the paper's greedy rule when every task is one goal.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import replace
from typing import TYPE_CHECKING, Any

import numpy as np

from ..distance import Distances
from ..errors import InputError
from ..solvers import assignment_cost
from ..state import EpisodeContext
from . import kernel
from .episode import Episode
from .loop import FixedWorld, World, resolve
from .models import REGISTRY, ExecutionModel, Start
from .options import EpisodeOptions
from .result import EpisodeResult, episode_result

if TYPE_CHECKING:
    from ..policies.base import Policy
    from ..runtime import Runtime
    from ..spec import StrategySpec
    from ..world import Scenario

__all__ = ["run_dynamic", "run_episode", "run_strategy", "run_task_pool"]


def run_episode(scenario: Scenario, policy: Policy, options: EpisodeOptions | None = None, *,
                distances: Distances | None = None, **changes: Any) -> EpisodeResult:
    """Run one policy on one scenario under ``options`` (default :class:`EpisodeOptions`).

    ``changes``: options to change for this call, by field name (``execution="strict"``, ``ranking="once"``,
    ...), validated like the options themselves. ``distances``: the scenario's
    :class:`~goalassign.distance.Distances`, if at hand (t = 0, before any event).
    """
    opts = options if options is not None else EpisodeOptions()
    if changes:
        opts = opts.with_(**changes)
    return _run(scenario, policy, opts, distances, bool(scenario.events) or opts.changing_world)


def run_dynamic(scenario: Scenario, policy: Policy, options: EpisodeOptions | None = None, *,
                distances: Distances | None = None) -> EpisodeResult:
    """:func:`run_episode` in a :class:`~goalassign.execution.changes.ChangingWorld` even when nothing changes
    (no events, no task stream): it then equals the fixed world's episode, with the dynamic stats."""
    return _run(scenario, policy, options if options is not None else EpisodeOptions(), distances, True)


def _run(scenario: Scenario, policy: Policy, opts: EpisodeOptions, distances: Distances | None,
         changing: bool) -> EpisodeResult:
    model = REGISTRY[opts.execution]
    if changing and not model.changing_worlds:
        raise InputError(f"world {scenario.name or '(unnamed)'} changes during the episode (events or a task "
                         f"stream): it runs under execution 'reference' only, not {opts.execution!r}")
    dist = distances if distances is not None else Distances(scenario)
    policy.start(EpisodeContext(scenario, dist, opts.seed, scenario.name, opts.trial))
    ep, world = _episode(scenario, policy, dist, opts, model, changing)
    start = _start(ep, world, opts)
    out = model.run(ep, opts, world, start)
    return episode_result(ep, out, opts, initial=start.initial, static_makespan=start.static_makespan,
                          optimal_makespan=None if changing else dist.optimal_makespan,
                          dynamic=world.stats(out.makespan))


def _episode(scenario: Scenario, policy: Policy, dist: Distances, opts: EpisodeOptions, model: ExecutionModel,
             changing: bool) -> tuple[Episode, World]:
    """The episode and its world at t = 0: in a changing world the agents see the world now, not the events
    to come."""
    world: World
    if changing:
        from .changes import ChangingWorld

        world = changing_world = ChangingWorld(scenario, dist, opts)
        observed = replace(scenario, events=())
        grid = changing_world.grid
    else:
        world, observed, grid = FixedWorld(scenario.k, own_only=model.own_target_only), scenario, None
    beliefs = None
    if opts.view_radius is not None:  # per-agent beliefs; the compiled kernel never runs them
        from .beliefs import Beliefs

        beliefs = Beliefs(observed, opts.view_radius, opts.goals_known, dynamic=changing)
    return Episode(scenario, policy, dist, opts, beliefs=beliefs, observed=observed, grid=grid), world


def _start(ep: Episode, world: World, opts: EpisodeOptions) -> Start:
    """The changes of step 0 and the targets resolved at t = 0 (greedy, optimal and min-sum resolved in the
    compiled kernel where it can), with their static cost."""
    agents = world.start(ep)
    targets: np.ndarray | None = None
    if world.over(agents):
        targets = np.full(ep.sc.k, -1, dtype=np.int64)
    elif not world.changes_world and ep.beliefs is None:
        targets = kernel.first_targets(ep, ep.policy, opts.protocol, opts.record_steps)
    if targets is None:
        targets = resolve(ep, agents)
    ep.state.targets = targets.copy()
    initial = [int(g) for g in targets]
    if world.changes_world:  # no static assignment scores a changing world
        return Start(agents, initial, None, None)
    static_mk, static_sum = assignment_cost(ep.dist.matrix, targets)  # None when some agent has no target
    return Start(agents, initial, static_mk, static_sum)


def run_strategy(scenario: Scenario, spec: StrategySpec | str, *, seed: int = 0, trial: int = 0,
                 distances: Distances | None = None, record_steps: bool = False,
                 runtime: Runtime | None = None) -> EpisodeResult:
    """Run a strategy (a :class:`~goalassign.spec.StrategySpec` or a bare policy name) on one scenario.

    ``runtime`` says where LLM policies cache and record calls (see :class:`~goalassign.runtime.Runtime`).
    """
    from ..policies import make_policy
    from ..spec import StrategySpec

    if isinstance(spec, str):
        spec = StrategySpec(policy=spec)  # type: ignore[arg-type,unused-ignore]
    if spec.horizon is not None:
        opts = EpisodeOptions.from_spec(spec, seed=seed, trial=trial)
        return run_task_pool(scenario, spec.policy, opts)
    if spec.policy == "lorr-greedy":  # one goal per task: the paper's greedy (module docstring)
        spec = spec.model_copy(update={"policy": "greedy", "name": spec.display_name})
    policy = make_policy(spec, runtime)
    try:
        opts = EpisodeOptions.from_spec(spec, seed=seed, trial=trial, record_steps=record_steps)
        return run_episode(scenario, policy, opts, distances=distances)
    finally:
        policy.close()


def shared_distances(scenario: Scenario, specs: Iterable[StrategySpec]) -> Distances | None:
    """The per-goal distance fields that ``specs`` on ``scenario`` can share, computed once; None when every
    spec is a task pool (``horizon``), which reads its own bounded field cache instead."""
    return Distances(scenario) if any(s.horizon is None for s in specs) else None


def run_task_pool(scenario: Scenario, scheduler: str, opts: EpisodeOptions) -> EpisodeResult:
    """One lifelong task-pool episode of ``opts.horizon`` steps (:func:`goalassign.lifelong.run_lifelong`),
    ``scheduler`` assigning open tasks to free agents, as an :class:`~goalassign.records.EpisodeRecord`.

    The record: ``makespan`` is the steps run (the horizon: not a result), ``failed`` False, ``collisions``
    the reference rules' collisions (0 under pibt), no arrivals, goals or static and optimal makespans (a task
    pool has none), and the numbers in ``stats.pool`` (:class:`~goalassign.records.TaskPoolStats`). An
    :class:`~goalassign.errors.InputError` naming the world: no task list, an execution that does not run
    task pools, a field cache too small for one step.
    """
    from ..fieldcache import CacheTooSmall
    from ..lifelong import LifelongOptions, run_lifelong
    from ..records import EpisodeStats
    from ..tasks import task_set

    if opts.horizon is None:
        raise ValueError("run_task_pool needs options with a horizon")
    where = scenario.name or "(unnamed)"
    if scenario.events:
        raise InputError(f"world {where} has events: a task pool (horizon) runs a fixed map, its tasks from the "
                         "task list")
    tasks = task_set(scenario, where)
    if tasks is None:
        raise InputError(f"world {where} has no task list (meta.lifelong): horizon runs task-pool problems only "
                         "(a LoRR problem .json, or a scenario converted from one)")
    try:
        lo = LifelongOptions(horizon=opts.horizon, scheduler=scheduler, seed=opts.seed,  # type: ignore[arg-type]
                             reassign=opts.reassign, switch_penalty=opts.switch_penalty,
                             execution=opts.execution)  # type: ignore[arg-type]
        st = run_lifelong(scenario, lo, tasks)
    except CacheTooSmall as exc:
        raise InputError(f"world {where}: {exc}") from None
    except ValueError as exc:  # an execution or scheduler the task pool does not run
        raise InputError(f"world {where}: {exc}") from None
    k = scenario.k
    return EpisodeResult(
        world=scenario.name, strategy=opts.strategy or scheduler, agents=st.agents, execution=st.execution,
        ranking="every-step" if opts.reassign == "never" else opts.reassign, makespan=st.horizon, failed=False,
        collisions=st.collisions, arrivals=[None] * k, finished_on=[None] * k, initial_targets=[-1] * k,
        static_makespan=None, optimal_makespan=None, stats=EpisodeStats(pool=st.part()), trial=opts.trial,
        seed=opts.seed,
    )
