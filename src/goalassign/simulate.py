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

import weakref
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from . import simkernel
from .distance import UNREACHABLE, Distances
from .policies.base import Policy
from .protocol import serial_dictatorship
from .records import EpisodeRecord, StepRecord
from .solvers import assignment_cost
from .state import AgentView, EpisodeContext, EpisodeState, Ranking
from .vocab import (
    EXECUTIONS,
    LOST_TARGETS,
    NAVIGATIONS,
    PROTOCOLS,
    RANK_STATUSES,
    RANKINGS,
    Execution,
    LostTarget,
    MapfSolver,
    Navigation,
    ProtocolMode,
    RankingMode,
    check,
)
from .world import MOVE_NAMES, MOVES, Scenario

if TYPE_CHECKING:
    from .llm.callrecord import ModelCall
    from .views import Beliefs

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
        """Every field as plain data; steps in their labelled form."""
        out = asdict(self)
        return {("steps" if k == "step_records" else k): (self.steps if k == "step_records" else v)
                for k, v in out.items()}


class _Grid:
    """Plain-Python views of a world's grid and distance fields, for the step loops.

    Built lazily and shared by every episode on the same :class:`Distances` (the
    bench runs several strategies per world); scalar reads from nested lists are
    much faster than from numpy arrays. A nested list costs about 36 bytes a cell
    (600 MB for one 4096x4096 field), so above :attr:`LIST_MAX_CELLS` cells the
    fields are read from their arrays instead (slower, but no copy).
    """

    #: Largest grid (cells) whose fields are copied into nested lists.
    LIST_MAX_CELLS = 1 << 20

    def __init__(self, distances: Distances) -> None:
        # No reference to ``distances`` itself: it is the weak key this object is stored under.
        self.arrays = distances.fields
        self.size = distances.scenario.size
        self.free: list[list[bool]] = (~distances.scenario.obstacles).tolist()
        self.fields: dict[int, list[list[int]]] = {}
        self.moves: dict[tuple[int, int], list[tuple[int, tuple[int, int]]]] = {}

    def field(self, goal: int) -> Any:
        """BFS distance field of ``goal``, read as ``field[row][col]`` (nested lists, or the array itself
        on grids above :attr:`LIST_MAX_CELLS`)."""
        if self.size * self.size > self.LIST_MAX_CELLS:
            return self.arrays[goal]
        f = self.fields.get(goal)
        if f is None:
            f = self.fields[goal] = self.arrays[goal].tolist()
        return f

    def neighbours(self, cell: tuple[int, int]) -> list[tuple[int, tuple[int, int]]]:
        """``(move index, cell)`` of the in-grid, obstacle-free neighbours, in MOVES order."""
        out = self.moves.get(cell)
        if out is None:
            n, free = self.size, self.free
            out = []
            for m, (dr, dc) in enumerate(MOVES):
                rr, cc = cell[0] + dr, cell[1] + dc
                if 0 <= rr < n and 0 <= cc < n and free[rr][cc]:
                    out.append((m, (rr, cc)))
            self.moves[cell] = out
        return out


_GRIDS: weakref.WeakKeyDictionary[Distances, _Grid] = weakref.WeakKeyDictionary()


class _Episode:
    """Mutable state of one simulated episode."""

    def __init__(
        self,
        scenario: Scenario,
        policy: Policy,
        distances: Distances,
        protocol: ProtocolMode,
        record_steps: bool,
    ) -> None:
        self.sc = scenario
        self.policy = policy
        self.dist = distances
        self.protocol = protocol
        self.record_steps = record_steps
        k = scenario.k
        self.state = EpisodeState(
            scenario=scenario,
            distances=distances,
            t=0,
            positions=scenario.agents.copy(),
            active=np.ones(k, dtype=bool),
            remaining=list(range(k)),
            targets=np.full(k, -1, dtype=np.int64),
            moves=[[] for _ in range(k)],
            choices=[[] for _ in range(k)],
        )
        #: Agent cells as tuples, kept equal to ``state.positions`` (plain Python reads are faster).
        self.cells: list[tuple[int, int]] = [(int(r), int(c)) for r, c in scenario.agents.tolist()]
        self.paths: list[list[tuple[int, int]]] = [[cell] for cell in self.cells]
        self.state.trail = self.paths  # the same lists: what the agents have walked so far
        self.state.answers = [[] for _ in range(k)]
        self.goal_at: dict[tuple[int, int], int] = {
            (int(r), int(c)): g for g, (r, c) in enumerate(scenario.goals.tolist())
        }
        self.steps: list[StepRecord] = []
        self.statuses: dict[str, int] = dict.fromkeys(RANK_STATUSES, 0)
        grid = _GRIDS.get(distances)
        if grid is None:
            grid = _GRIDS[distances] = _Grid(distances)
        self.field = grid.field
        self.neighbours = grid.neighbours
        #: Per-agent belief maps under partial observability (``view_radius``; :mod:`goalassign.views`).
        self.beliefs: Beliefs | None = None
        #: (rounds, message_tokens) of protocol ``negotiate`` (:mod:`goalassign.negotiation`).
        self.negotiation = (1, 64)

    def move(self, i: int, cell: tuple[int, int], m: int) -> None:
        """Agent ``i`` steps to the neighbour ``cell`` (move ``m``)."""
        self.cells[i] = cell
        self.state.positions[i] = cell
        self.state.moves[i].append(MOVE_NAMES[m])
        self.paths[i].append(cell)

    def stay(self, i: int) -> None:
        self.state.moves[i].append("stay")
        self.paths[i].append(self.cells[i])

    def _ask(self, agents: list[int]) -> dict[int, Ranking]:
        bel = self.beliefs
        views = [AgentView(i, self.state if bel is None else bel.state_for(i, self.state), self.policy.information)
                 for i in agents]
        answers = self.policy.rank_many(views)
        out: dict[int, Ranking] = {}
        remaining = set(self.state.remaining)
        for i, ans in zip(agents, answers, strict=True):
            goals = [int(g) for g in ans.goals]
            if len(set(goals)) != len(goals) or not set(goals) <= remaining:
                raise ValueError(f"policy {self.policy.name} returned an invalid ranking {goals}")
            out[i] = ans
            self.statuses[ans.status] = self.statuses.get(ans.status, 0) + 1
        return out

    def rank_and_resolve(self, agents: list[int]) -> np.ndarray:
        """One protocol round (or two) for the active ``agents``; returns targets (k,), -1 = none."""
        st = self.state
        messages: tuple[tuple[int, int, str], ...] = ()
        if self.protocol == "negotiate":  # R rounds of broadcast messages first
            from .negotiation import negotiate

            messages = tuple((m.round, m.agent, m.text) for m in negotiate(self, agents, *self.negotiation))
        answers = self._ask(agents)
        provisional: np.ndarray | None = None
        if self.protocol == "two-round":
            provisional = np.full(self.sc.k, -1, dtype=np.int64)
            first = serial_dictatorship([answers[i].goals for i in agents])
            provisional[agents] = first
            st.provisional = provisional
            answers_r2 = self._ask(agents)
            st.provisional = None
            round1 = answers
            answers = answers_r2
        resolved = serial_dictatorship([answers[i].goals for i in agents])
        targets = np.full(self.sc.k, -1, dtype=np.int64)
        targets[agents] = resolved
        for i, g in zip(agents, resolved, strict=True):
            st.choices[i].append(g)
            ans = answers[i]
            st.answers[i].append((int(st.t), int(ans.goals[0]) if ans.goals else -1, ans.info.get("explanation")))
        if self.record_steps:
            self.steps.append(StepRecord(
                t=int(st.t),
                agents=tuple(agents),
                positions=tuple((int(st.positions[i][0]), int(st.positions[i][1])) for i in agents),
                rankings=tuple(tuple(int(g) for g in answers[i].goals) for i in agents),
                targets=tuple(int(g) for g in resolved),
                status=tuple(str(answers[i].status) for i in agents),
                reasoning=tuple(answers[i].info.get("reasoning") or None for i in agents),
                provisional=None if provisional is None else tuple(int(provisional[i]) for i in agents),
                round1=None if provisional is None else tuple(tuple(int(g) for g in round1[i].goals) for i in agents),
                messages=messages,
            ))
        return targets


def _bfs_path(field_: np.ndarray, start: tuple[int, int], size: int) -> list[tuple[int, int]]:
    """Shortest path down a goal's distance field (ties up, down, left, right)."""
    path = [start]
    r, c = start
    d = int(field_[r, c])
    if d == UNREACHABLE:
        return path
    while d > 0:
        for dr, dc in MOVES:
            rr, cc = r + dr, c + dc
            if 0 <= rr < size and 0 <= cc < size and int(field_[rr, cc]) == d - 1:
                r, c, d = rr, cc, d - 1
                path.append((r, c))
                break
    return path


def _finish(
    ep: _Episode, agents: list[int], t: int, arrivals: list[int | None], finished_on: list[int | None],
    own_only: bool,
) -> list[int]:
    """An agent standing on an unclaimed goal (``own_only``: its own target) finishes and claims it.

    Returns the agents still active.
    """
    st = ep.state
    still = []
    for i in agents:
        g = ep.goal_at.get(ep.cells[i])
        if g is None or g not in st.remaining or (own_only and g != st.targets[i]):
            still.append(i)
            continue
        st.active[i] = False
        st.remaining.remove(g)
        arrivals[i] = t
        finished_on[i] = g
    return still


def _drop_lost_targets(st: EpisodeState, agents: list[int]) -> None:
    """Rank once: an active agent whose target was claimed by another agent has no target any more."""
    remaining = set(st.remaining)
    for i in agents:
        if st.targets[i] >= 0 and int(st.targets[i]) not in remaining:
            st.targets[i] = -1


def collide(ep: _Episode, agents: list[int], proposals: dict[int, tuple[tuple[int, int], int]]) -> int:
    """Step 4 of the reference rules: in index order, each agent of ``agents`` moves to its proposed
    ``(cell, move index)`` unless a lower-numbered agent proposed that cell this step (a collision: it
    stays, as does an agent with no proposal). Returns the collisions counted."""
    proposed: set[tuple[int, int]] = set()
    collisions = 0
    for i in agents:
        prop = proposals.get(i)
        if prop is not None and prop[0] in proposed:
            collisions += 1
            prop = None
        if prop is None:
            ep.stay(i)
        else:
            proposed.add(prop[0])
            ep.move(i, prop[0], prop[1])
    return collisions


def _step_reference(ep: _Episode, agents: list[int]) -> int:
    """Move and collide (steps 3 and 4 of the reference rules); returns the collisions counted."""
    targets = ep.state.targets.tolist()
    occupied = {ep.cells[i] for i in agents}  # cells occupied at the start of the step
    proposals: dict[int, tuple[tuple[int, int], int]] = {}
    for i in agents:
        g = targets[i]
        best: tuple[int, int] | None = None
        best_d = best_m = 0
        f = ep.field(g) if g >= 0 else None
        if ep.beliefs is not None:  # partial observability: the agent's own belief field (or exploration)
            f = ep.beliefs.field(i, g, ep.cells[i])
        if f is not None:
            # The free neighbour nearest the target, even if farther than the current cell;
            # strict < keeps the first in MOVES order (up, down, left, right) on ties. A neighbour
            # from which the target cannot be reached is never taken: with none left, the agent stands.
            for m, cell in ep.neighbours(ep.cells[i]):
                if cell in occupied:
                    continue
                d = f[cell[0]][cell[1]]
                if d == UNREACHABLE:
                    continue
                if best is None or d < best_d:
                    best, best_d, best_m = cell, d, m
        if best is not None:
            proposals[i] = (best, best_m)
    return collide(ep, agents, proposals)


def _step_strict(ep: _Episode, agents: list[int]) -> int:
    """Conflict-free stepping along shortest paths; returns how many moves were blocked."""
    st = ep.state
    targets = st.targets.tolist()
    cur = {i: ep.cells[i] for i in agents}
    want: dict[int, tuple[int, int]] = {}
    move_of: dict[int, int] = {}
    for i in agents:
        g = targets[i]
        want[i] = cur[i]
        f = ep.field(g) if g >= 0 else None
        if ep.beliefs is not None:  # partial observability: the agent's own belief field (or exploration)
            f = ep.beliefs.field(i, g, cur[i])
        if f is None:
            continue
        d0 = f[cur[i][0]][cur[i][1]]
        if d0 <= 0:
            continue
        for m, cell in ep.neighbours(cur[i]):
            if f[cell[0]][cell[1]] == d0 - 1:
                want[i] = cell
                move_of[i] = m
                break
    blocked = 0
    changed = True
    while changed:
        changed = False
        staying = {cur[i] for i in agents if want[i] == cur[i]}
        owner: dict[tuple[int, int], int] = {}
        for i in agents:  # index order: the lower-numbered agent keeps a contested cell
            if want[i] == cur[i]:
                continue
            cell = want[i]
            if cell in staying or cell in owner:
                want[i] = cur[i]
                blocked += 1
                changed = True
                continue
            owner[cell] = i
        by_cell = {cur[i]: i for i in agents}
        for i in agents:
            j = by_cell.get(want[i])
            if j is not None and j != i and want[j] == cur[i] and i > j:
                want[i] = cur[i]  # swap: the higher-numbered agent waits
                blocked += 1
                changed = True
    for i in agents:
        if want[i] != cur[i]:
            ep.move(i, want[i], move_of[i])
        else:
            ep.stay(i)
    return blocked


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
class _Outcome:
    """How an execution model ended an episode (0-based agents and goals, as in :class:`EpisodeResult`)."""

    makespan: int
    failed: bool
    arrivals: list[int | None]
    finished_on: list[int | None]
    collisions: int = 0
    sum_of_costs: int | None = None
    error: str | None = None


def _walked(t: int, failed: bool, max_steps: int, arrivals: list[int | None], finished_on: list[int | None],
            collisions: int) -> _Outcome:
    """The outcome of a step simulation that stopped at step ``t``: a failure counts ``max_steps``."""
    soc = None if failed else int(sum(a for a in arrivals if a is not None))
    return _Outcome(max_steps if failed else t, failed, arrivals, finished_on, collisions, soc)


def _run_static(ep: _Episode, initial: list[int], static_mk: int | None, static_sum: int | None,
                max_steps: int) -> _Outcome:
    """Execution ``static``: every agent walks its BFS shortest path to its t=0 target, not simulated."""
    dist, k = ep.dist, ep.sc.k
    arrivals: list[int | None] = [None] * k
    finished_on: list[int | None] = [None] * k
    for i, g in enumerate(initial):
        if g >= 0 and dist.matrix[i, g] != UNREACHABLE:
            arrivals[i] = int(dist.matrix[i, g])
            finished_on[i] = g
            ep.paths[i] = _bfs_path(dist.fields[g], ep.paths[i][0], ep.sc.size)
    failed = static_mk is None
    return _Outcome(max_steps if failed else int(static_mk or 0), failed, arrivals, finished_on, 0, static_sum)


def _run_mapf(ep: _Episode, initial: list[int], solver: MapfSolver, max_steps: int) -> _Outcome:
    """Execution ``mapf``: conflict-free paths for the t=0 targets (:mod:`goalassign.mapf`)."""
    from .mapf import plan_paths

    plan = plan_paths(ep.sc, initial, ep.dist, solver=solver, max_steps=max_steps)
    ep.paths = plan.paths
    ep.policy.count("mapf_expanded", plan.expanded)
    arrivals = list(plan.arrivals)
    finished_on = [g if a is not None else None for g, a in zip(initial, arrivals, strict=True)]
    # A planner's error goes in the result's error, not in its steps.
    return _Outcome(max_steps if plan.failed else plan.makespan, plan.failed, arrivals, finished_on, 0,
                    plan.sum_of_costs, plan.error)


def _run_compiled(ep: _Episode, opts: EpisodeOptions) -> _Outcome:
    """The reference loop of :func:`_run_steps`, compiled (:mod:`goalassign.simkernel`: classical policies)."""
    max_steps = opts.max_steps
    sim = simkernel.run_reference(ep, ep.policy, ranking=opts.ranking, max_steps=max_steps,
                                  lost_target=opts.lost_target)
    ep.paths = sim.paths
    ep.statuses["ok"] += sim.ranked
    return _walked(sim.t, sim.failed, max_steps, sim.arrivals, sim.finished_on, sim.collisions)


def _run_steps(ep: _Episode, opts: EpisodeOptions) -> _Outcome:
    """Executions ``reference`` and ``strict``, step by step in Python (every policy, step records)."""
    step = _step_reference if opts.execution == "reference" else _step_strict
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
        agents = _finish(ep, agents, t, arrivals, finished_on, own_only)
        if ranking == "once" and lost_target == "stand":
            _drop_lost_targets(st, agents)
    return _walked(t, bool(agents), max_steps, arrivals, finished_on, collisions)


def episode_result(ep: _Episode, out: _Outcome, opts: EpisodeOptions, *, initial: list[int],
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
    ep = _Episode(scenario, policy, dist, opts.protocol, opts.record_steps)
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
