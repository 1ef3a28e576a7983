"""One episode's state: :class:`Episode`, built once, and :class:`Grid`, its plain-Python view of the grid.

:class:`Episode` holds what changes during a run (positions, targets, claimed goals,
paths, step records) and asks its policy and protocol for targets
(:meth:`Episode.rank_and_resolve`). It is built once, with everything it needs
(options, beliefs); nothing rebinds its fields from outside: a world that changes
during the episode hands it the new world through :meth:`Episode.change_world`.
The step rules are functions of it (:mod:`goalassign.execution.rules`).
"""

from __future__ import annotations

import weakref
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np

from ..distance import Distances
from ..protocol import serial_dictatorship
from ..records import StepRecord
from ..state import AgentView, EpisodeState, Ranking
from ..vocab import RANK_STATUSES
from ..world import MOVE_NAMES, MOVES, Scenario

if TYPE_CHECKING:
    from ..policies.base import Policy
    from .beliefs import Beliefs
    from .options import EpisodeOptions

__all__ = ["Episode", "Grid"]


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


T = TypeVar("T")


def per_distances(table: weakref.WeakKeyDictionary[Distances, T], distances: Distances,
                  build: Callable[[Distances], T]) -> T:
    """What ``build`` derives from ``distances``, built once and kept in ``table`` while they live (shared by
    every episode on the same distances: the bench runs several strategies per world)."""
    out = table.get(distances)
    if out is None:
        out = table[distances] = build(distances)
    return out


_GRIDS: weakref.WeakKeyDictionary[Distances, Grid] = weakref.WeakKeyDictionary()


def shared_grid(distances: Distances) -> Grid:
    """The :class:`Grid` of ``distances``, built once and shared by every episode on them."""
    return per_distances(_GRIDS, distances, Grid)


class Episode:
    """Mutable state of one simulated episode."""

    def __init__(self, scenario: Scenario, policy: Policy, distances: Distances, opts: EpisodeOptions, *,
                 beliefs: Beliefs | None = None, observed: Scenario | None = None, grid: Grid | None = None) -> None:
        """``observed``: the world the agents see at t = 0 (default ``scenario``; a changing world shows
        its initial state without the events to come). ``beliefs``: per-agent belief maps under partial
        observability (:mod:`goalassign.execution.beliefs`). ``grid``: the step rules' view of the grid
        (default: the one shared by every episode on ``distances``; a changing world brings its own)."""
        self.sc = scenario
        self.policy = policy
        self.dist = distances
        self.opts = opts
        self.protocol = opts.protocol
        self.record_steps = opts.record_steps
        k = scenario.k
        self.state = EpisodeState(
            scenario=observed if observed is not None else scenario,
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
        self.grid = grid if grid is not None else shared_grid(distances)
        #: Per-agent belief maps under partial observability (``view_radius``).
        self.beliefs: Beliefs | None = beliefs
        #: (rounds, message_tokens) of protocol ``negotiate`` (:mod:`goalassign.execution.negotiation`).
        self.negotiation = (int(opts.rounds), int(opts.message_tokens))
        #: Messages broadcast so far and their tokens (the episode's :class:`~goalassign.records.NegotiationStats`).
        self.messages = 0
        self.message_tokens = 0

    def field(self, goal: int) -> Any:
        """BFS distance field of ``goal`` in the world as it is now (:meth:`Grid.field`)."""
        return self.grid.field(goal)

    def neighbours(self, cell: tuple[int, int]) -> list[tuple[int, tuple[int, int]]]:
        """The free neighbours of ``cell`` in the world as it is now (:meth:`Grid.neighbours`)."""
        return self.grid.neighbours(cell)

    def change_world(self, scenario: Scenario, distances: Distances, grid: Grid) -> None:
        """The world changed during the episode (:mod:`goalassign.execution.changes`): the agents now see
        ``scenario`` with its ``distances``, and the step rules read ``grid``."""
        self.sc = scenario
        self.dist = distances
        self.grid = grid
        self.state.scenario = scenario
        self.state.distances = distances
        if self.beliefs is not None:
            self.beliefs.world_changed(scenario)

    def add_goal(self, g: int, cell: tuple[int, int]) -> None:
        """Goal ``g`` (the next id) appears at ``cell``, unclaimed."""
        self.state.remaining.append(g)  # ids grow, so ``remaining`` stays in letter order
        self.goal_at[cell] = g

    def remove_agent(self, i: int) -> None:
        """Agent ``i`` leaves the board (nothing happens to an agent that has already left it)."""
        self.state.active[i] = False
        self.state.targets[i] = -1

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
            st.answers[i].append((int(st.t), int(ans.goals[0]) if ans.goals else -1, ans.explanation))
        if self.record_steps:
            self.steps.append(StepRecord(
                t=int(st.t),
                agents=tuple(agents),
                positions=tuple((int(st.positions[i][0]), int(st.positions[i][1])) for i in agents),
                rankings=tuple(tuple(int(g) for g in answers[i].goals) for i in agents),
                targets=tuple(int(g) for g in resolved),
                status=tuple(str(answers[i].status) for i in agents),
                reasoning=tuple(answers[i].reasoning or None for i in agents),
                provisional=None if provisional is None else tuple(int(provisional[i]) for i in agents),
                round1=None if provisional is None else tuple(tuple(int(g) for g in round1[i].goals) for i in agents),
                messages=messages,
            ))
        return targets
