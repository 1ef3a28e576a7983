"""Execution models: from rankings to a makespan.

``reference``
    The paper's step simulation, exactly as ``docs/reference-semantics.md``
    states it: rank, resolve by index priority, every agent with a target moves
    to the free neighbour (not occupied at the start of the step) nearest its
    target (ties up, down, left, right), even if that is farther; on a
    same-cell proposal the higher-numbered agent stays (one collision per
    losing agent); an agent standing on *any* unclaimed goal finishes and
    claims it. ``max_steps`` (100) without everyone finished is a failure,
    counted as ``max_steps``.
``static``
    The largest BFS distance of the assignment resolved at t=0 (how the paper
    scored Optimal and Random). Not simulated; paths are BFS shortest paths.
``strict``
    Ours: agents finish only on their own target, step only to a neighbour
    strictly nearer it or wait, vertex and swap conflicts are forbidden (the
    higher-numbered agent waits), following into a cell vacated in the same
    step is allowed. Deadlock runs into ``max_steps`` and fails.
``mapf``
    Conflict-free paths for the t=0 assignment from a MAPF solver
    (:mod:`goalassign.mapf`), checked by our own plan checker.

Ranking is ``once`` (rank and resolve at t=0 only; targets then stay fixed)
or ``every-step``. Under ``once``, an agent whose target another agent claims
first has lost it: with ``lost_target="stand"`` (the reference code's rule, the
default) it has no target from then on and stands still, so the run fails at
the step limit; with ``"walk"`` it keeps walking toward the claimed cell and
may finish on another unclaimed goal it steps on.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any

from . import simkernel
from .distance import UNREACHABLE, Distances
from .episode import Episode, bfs_path, drop_lost_targets, finish, step_reference, step_strict
from .policies.base import Policy
from .records import EpisodeRecord, StepRecord
from .solvers import assignment_cost
from .state import EpisodeContext
from .vocab import (
    EXECUTIONS,
    LOST_TARGETS,
    NAVIGATIONS,
    PROTOCOLS,
    RANKINGS,
    Execution,
    LostTarget,
    MapfSolver,
    Navigation,
    ProtocolMode,
    RankingMode,
    check,
)
from .world import Scenario

if TYPE_CHECKING:
    from .llm.callrecord import ModelCall

__all__ = ["EXECUTIONS", "PROTOCOLS", "RANKINGS", "EpisodeOptions", "EpisodeResult", "Execution", "LostTarget",
           "ProtocolMode", "RankingMode", "run_episode"]


@dataclass
class EpisodeResult:
    """Everything one run of one strategy on one world produced.

    Agents and goals are 0-based indices here; :meth:`to_json` gives the
    public form (agent numbers from "1", goal letters), and
    :class:`goalassign.records.EpisodeRecord` the stored one.
    """

    world: str
    strategy: str
    execution: str
    ranking: str
    k: int
    makespan: int
    failed: bool
    collisions: int
    arrivals: list[int | None]
    finished_on: list[int | None]
    initial_targets: list[int]
    static_makespan: int | None
    optimal_makespan: int | None
    paths: list[list[tuple[int, int]]]
    sum_of_costs: int | None = None
    #: One record per ranking step (with ``record_steps``), 0-based; :attr:`steps` labels them.
    step_records: list[StepRecord] = field(default_factory=list)
    stats: dict[str, Any] = field(default_factory=dict)
    #: Per-call records of LLM policies (``Policy.records()``: typed, one per model call; ``to_record()`` is
    #: the stored JSON), empty for classical policies.
    calls: list[ModelCall] = field(default_factory=list)
    error: str | None = None

    @property
    def steps(self) -> list[dict[str, Any]]:
        """The step records in their labelled form (:meth:`goalassign.records.StepRecord.to_row`)."""
        return [s.to_row() for s in self.step_records]

    def to_json(self, *, paths: bool = False, steps: bool = False) -> dict[str, Any]:
        """The public JSON (:meth:`goalassign.records.EpisodeRecord.to_json`)."""
        return EpisodeRecord.from_result(self).to_json(paths=paths, steps=steps)

    def to_dict(self) -> dict[str, Any]:
        """Every field as plain data; steps in their labelled form, calls in their stored form
        (:meth:`goalassign.llm.callrecord.ModelCall.to_record`)."""
        out = asdict(self)
        out["step_records"] = self.steps
        out["calls"] = [c.to_record() for c in self.calls]
        return {("steps" if k == "step_records" else k): v for k, v in out.items()}


@dataclass(frozen=True)
class EpisodeOptions:
    """How one episode runs: every argument of :func:`run_episode` but the world, the policy and its distances.

    Built once by :func:`run_episode` and handed to the execution model that runs the episode (here, or
    :func:`goalassign.dynamic.run_dynamic`). Construction raises ValueError for an option outside the
    vocabulary (:mod:`goalassign.vocab`) or a combination that cannot run.
    """

    execution: Execution = "reference"
    ranking: RankingMode = "every-step"
    protocol: ProtocolMode = "one-round"
    #: Step limit; not finishing within it is a failure, counted as ``max_steps``.
    max_steps: int = 100
    #: Seed of the policy's randomness and of a task stream.
    seed: int = 0
    #: Display name of the strategy (the policy's name when None).
    strategy: str | None = None
    trial: int = 0
    record_steps: bool = False
    mapf_solver: MapfSolver = "lacam"
    lost_target: LostTarget = "stand"
    #: Partial observability (:mod:`goalassign.views`); None is full information.
    view_radius: int | None = None
    goals_known: bool = False
    #: Protocol ``negotiate`` (:mod:`goalassign.negotiation`): rounds and tokens per message.
    rounds: int = 1
    message_tokens: int = 64
    #: ``"llm"`` asks every agent's model for its moves (:mod:`goalassign.navigation`).
    navigation: Navigation = "bfs"
    #: A seeded task stream (:func:`goalassign.events.poisson_stream`): goals and goals per step.
    stream_goals: int | None = None
    stream_rate: float | None = None

    def __post_init__(self) -> None:
        check(self.execution, EXECUTIONS, "execution")
        check(self.ranking, RANKINGS, "ranking")
        check(self.protocol, PROTOCOLS, "protocol")
        if self.max_steps < 1:
            raise ValueError("max_steps must be >= 1")
        check(self.lost_target, LOST_TARGETS, "lost_target")
        check(self.navigation, NAVIGATIONS, "navigation")
        if self.navigation == "llm" and self.execution != "reference":
            raise ValueError("navigation 'llm' needs execution 'reference'")


@dataclass
class Outcome:
    """How an execution model ended an episode (0-based agents and goals, as in :class:`EpisodeResult`)."""

    makespan: int
    failed: bool
    arrivals: list[int | None]
    finished_on: list[int | None]
    collisions: int = 0
    sum_of_costs: int | None = None
    error: str | None = None


def _walked(t: int, failed: bool, max_steps: int, arrivals: list[int | None], finished_on: list[int | None],
            collisions: int) -> Outcome:
    """The outcome of a step simulation that stopped at step ``t``: a failure counts ``max_steps``."""
    soc = None if failed else int(sum(a for a in arrivals if a is not None))
    return Outcome(max_steps if failed else t, failed, arrivals, finished_on, collisions, soc)


def _run_static(ep: Episode, initial: list[int], static_mk: int | None, static_sum: int | None,
                max_steps: int) -> Outcome:
    """Execution ``static``: every agent walks its BFS shortest path to its t=0 target, not simulated."""
    dist, k = ep.dist, ep.sc.k
    arrivals: list[int | None] = [None] * k
    finished_on: list[int | None] = [None] * k
    for i, g in enumerate(initial):
        if g >= 0 and dist.matrix[i, g] != UNREACHABLE:
            arrivals[i] = int(dist.matrix[i, g])
            finished_on[i] = g
            ep.paths[i] = bfs_path(dist.fields[g], ep.paths[i][0], ep.sc.size)
    failed = static_mk is None
    return Outcome(max_steps if failed else int(static_mk or 0), failed, arrivals, finished_on, 0, static_sum)


def _run_mapf(ep: Episode, initial: list[int], solver: MapfSolver, max_steps: int) -> Outcome:
    """Execution ``mapf``: conflict-free paths for the t=0 targets (:mod:`goalassign.mapf`)."""
    from .mapf import plan_paths

    plan = plan_paths(ep.sc, initial, ep.dist, solver=solver, max_steps=max_steps)
    ep.paths = plan.paths
    ep.policy.count("mapf_expanded", plan.expanded)
    arrivals = list(plan.arrivals)
    finished_on = [g if a is not None else None for g, a in zip(initial, arrivals, strict=True)]
    # A planner's error goes in the result's error, not in its steps.
    return Outcome(max_steps if plan.failed else plan.makespan, plan.failed, arrivals, finished_on, 0,
                    plan.sum_of_costs, plan.error)


def _run_compiled(ep: Episode, opts: EpisodeOptions) -> Outcome:
    """The reference loop of :func:`_run_steps`, compiled (:mod:`goalassign.simkernel`: classical policies)."""
    max_steps = opts.max_steps
    sim = simkernel.run_reference(ep, ep.policy, ranking=opts.ranking, max_steps=max_steps,
                                  lost_target=opts.lost_target)
    ep.paths = sim.paths
    ep.statuses["ok"] += sim.ranked
    return _walked(sim.t, sim.failed, max_steps, sim.arrivals, sim.finished_on, sim.collisions)


def _run_steps(ep: Episode, opts: EpisodeOptions) -> Outcome:
    """Executions ``reference`` and ``strict``, step by step in Python (every policy, step records)."""
    step = step_reference if opts.execution == "reference" else step_strict
    if opts.navigation == "llm":  # the agents' models pick the moves, under the same rules
        from .navigation import step_llm

        step = step_llm
    st, k = ep.state, ep.sc.k
    ranking, max_steps, lost_target = opts.ranking, opts.max_steps, opts.lost_target
    own_only = opts.execution == "strict"
    arrivals: list[int | None] = [None] * k
    finished_on: list[int | None] = [None] * k
    collisions = t = 0
    agents = st.active_agents
    while agents and t < max_steps:
        if t > 0 and ranking == "every-step":
            st.targets = ep.rank_and_resolve(agents)
        collisions += step(ep, agents)
        t += 1
        st.t = t
        agents = finish(ep, agents, t, arrivals, finished_on, own_only)
        if ranking == "once" and lost_target == "stand":
            drop_lost_targets(st, agents)
    return _walked(t, bool(agents), max_steps, arrivals, finished_on, collisions)


def episode_result(ep: Episode, out: Outcome, opts: EpisodeOptions, *, initial: list[int],
                   static_makespan: int | None, optimal_makespan: int | None,
                   extra_stats: dict[str, Any] | None = None) -> EpisodeResult:
    """The :class:`EpisodeResult` of a finished episode: its outcome, paths, steps, counters and calls."""
    stats = {f"status_{k_}": v for k_, v in ep.statuses.items()}
    stats.update(ep.policy.stats())
    stats.update(extra_stats or {})
    return EpisodeResult(
        world=ep.sc.name,
        strategy=opts.strategy or ep.policy.name,
        execution=opts.execution,
        ranking=opts.ranking,
        k=ep.sc.k,
        makespan=int(out.makespan),
        failed=bool(out.failed),
        collisions=int(out.collisions),
        arrivals=out.arrivals,
        finished_on=out.finished_on,
        initial_targets=initial,
        static_makespan=static_makespan,
        optimal_makespan=optimal_makespan,
        paths=ep.paths,
        sum_of_costs=out.sum_of_costs,
        step_records=ep.steps,
        stats=stats,
        calls=ep.policy.records(),
        error=out.error,
    )


def run_episode(
    scenario: Scenario,
    policy: Policy,
    *,
    execution: Execution = "reference",
    ranking: RankingMode = "every-step",
    protocol: ProtocolMode = "one-round",
    max_steps: int = 100,
    seed: int = 0,
    strategy: str | None = None,
    trial: int = 0,
    distances: Distances | None = None,
    record_steps: bool = False,
    mapf_solver: MapfSolver = "lacam",
    lost_target: LostTarget = "stand",
    view_radius: int | None = None,
    goals_known: bool = False,
    rounds: int = 1,
    message_tokens: int = 64,
    navigation: Navigation = "bfs",
    stream_goals: int | None = None,
    stream_rate: float | None = None,
) -> EpisodeResult:
    """Run one strategy (a policy plus execution options) on one scenario.

    ``view_radius``: partial observability (:mod:`goalassign.views`); None is full information.
    ``rounds``, ``message_tokens``: protocol ``negotiate`` (:mod:`goalassign.negotiation`).
    ``navigation``: ``"llm"`` asks every agent's model for its moves (:mod:`goalassign.navigation`;
    reference execution, LLM policies); ``"bfs"`` is the reference rule.
    ``stream_goals``, ``stream_rate``: a seeded task stream; it, or events in ``scenario``, make the
    episode a dynamic one (:mod:`goalassign.dynamic`).
    """
    opts = EpisodeOptions(
        execution=execution, ranking=ranking, protocol=protocol, max_steps=max_steps, seed=seed, strategy=strategy,
        trial=trial, record_steps=record_steps, mapf_solver=mapf_solver, lost_target=lost_target,
        view_radius=view_radius, goals_known=goals_known, rounds=rounds, message_tokens=message_tokens,
        navigation=navigation, stream_goals=stream_goals, stream_rate=stream_rate)
    if scenario.events or stream_goals is not None:  # the world changes during the episode
        from .dynamic import run_dynamic

        return run_dynamic(scenario, policy, opts, distances=distances)
    return _run_fixed(scenario, policy, opts, distances)


def _run_fixed(scenario: Scenario, policy: Policy, opts: EpisodeOptions, distances: Distances | None) -> EpisodeResult:
    """:func:`run_episode` in a world that does not change: rank at t=0, then the execution model runs."""
    dist = distances if distances is not None else Distances(scenario)
    optimal_makespan = dist.optimal_makespan
    policy.start(EpisodeContext(scenario, dist, opts.seed, scenario.name, opts.trial))
    ep = Episode(scenario, policy, dist, opts.protocol, opts.record_steps)
    if opts.view_radius is not None:  # per-agent beliefs; the compiled kernel never runs them
        from .views import Beliefs

        ep.beliefs = Beliefs(scenario, opts.view_radius, opts.goals_known)
    ep.negotiation = (int(opts.rounds), int(opts.message_tokens))

    # greedy, optimal, min-sum: resolved in the kernel; else None
    targets0 = (simkernel.first_targets(ep, policy, opts.protocol, opts.record_steps) if ep.beliefs is None
                else None)
    if targets0 is None:
        targets0 = ep.rank_and_resolve(ep.state.active_agents)
    ep.state.targets = targets0.copy()
    initial = [int(g) for g in targets0]
    static_mk, static_sum = assignment_cost(dist.matrix, targets0)  # None when some agent has no reachable target

    if opts.execution == "static":
        out = _run_static(ep, initial, static_mk, static_sum, opts.max_steps)
    elif opts.execution == "mapf":
        out = _run_mapf(ep, initial, opts.mapf_solver, opts.max_steps)
    elif ep.beliefs is None and opts.navigation == "bfs" and simkernel.covers(
            policy, opts.execution, opts.ranking, opts.protocol, opts.record_steps):
        out = _run_compiled(ep, opts)
    else:
        out = _run_steps(ep, opts)
    return episode_result(ep, out, opts, initial=initial, static_makespan=static_mk,
                          optimal_makespan=optimal_makespan)
