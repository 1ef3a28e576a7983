"""One simulated episode's mutable state and the reference rules it steps by.

:class:`Episode` holds what changes during a run (positions, targets, claimed
goals, paths, step records) and asks its policy and protocol for targets
(:meth:`Episode.rank_and_resolve`). The step rules are functions of it, one per
rule of ``docs/semantics.md``: :func:`step_reference` (move and collide, the
paper's rules), :func:`step_strict` (ours), :func:`collide`, :func:`finish` and
:func:`drop_lost_targets`. :mod:`goalassign.simulate` (static worlds),
:mod:`goalassign.dynamic` (changing worlds), :mod:`goalassign.navigation` (LLM
moves) and :mod:`goalassign.negotiation` run episodes with them;
:mod:`goalassign.simkernel` compiles the same rules for the classical policies.
"""

from __future__ import annotations

import weakref
from typing import TYPE_CHECKING, Any

import numpy as np

from .distance import UNREACHABLE, Distances
from .policies.base import Policy
from .protocol import serial_dictatorship
from .records import StepRecord
from .state import AgentView, EpisodeState, Ranking
from .vocab import RANK_STATUSES, ProtocolMode
from .world import MOVE_NAMES, MOVES, Scenario

if TYPE_CHECKING:
    from .views import Beliefs

__all__ = ["Episode", "Grid", "bfs_path", "collide", "drop_lost_targets", "finish", "step_reference", "step_strict"]


class Grid:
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


_GRIDS: weakref.WeakKeyDictionary[Distances, Grid] = weakref.WeakKeyDictionary()


class Episode:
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
            grid = _GRIDS[distances] = Grid(distances)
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


def bfs_path(field_: np.ndarray, start: tuple[int, int], size: int) -> list[tuple[int, int]]:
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


def finish(
    ep: Episode, agents: list[int], t: int, arrivals: list[int | None], finished_on: list[int | None],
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


def drop_lost_targets(st: EpisodeState, agents: list[int]) -> None:
    """Rank once: an active agent whose target was claimed by another agent has no target any more."""
    remaining = set(st.remaining)
    for i in agents:
        if st.targets[i] >= 0 and int(st.targets[i]) not in remaining:
            st.targets[i] = -1


def collide(ep: Episode, agents: list[int], proposals: dict[int, tuple[tuple[int, int], int]]) -> int:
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


def step_reference(ep: Episode, agents: list[int]) -> int:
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


def step_strict(ep: Episode, agents: list[int]) -> int:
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
