"""What an agent observes during an episode: the shared state, one agent's view, and a policy's answer.

The ground floor of the simulator and of everything that reads an episode's
state (prompts, answer parsing, negotiation, belief maps, navigation): it
imports only :mod:`goalassign.distance`, :mod:`goalassign.vocab` and
:mod:`goalassign.world`, never a policy. :class:`EpisodeState` is what every
agent can observe at the start of a step, :class:`AgentView` one agent's view
of it, :class:`Ranking` a policy's answer and :class:`EpisodeContext` what a
policy is handed once per episode. The ranking-policy interface
(:class:`goalassign.policies.base.Policy`) builds on these and re-exports them.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .distance import UNREACHABLE, Distances
from .vocab import Information, RankStatus
from .world import Scenario

__all__ = ["AgentView", "EpisodeContext", "EpisodeState", "Message", "MoveQuery", "Neighbour", "Ranking", "bfs_move"]


@dataclass(frozen=True)
class Message:
    """One broadcast message of protocol ``negotiate``: timestep, round (1-based), agent (0-based), one line
    of text, its tokens."""

    t: int
    round: int
    agent: int
    text: str
    tokens: int

    def to_dict(self) -> dict[str, Any]:
        """The message as a prompt shows it (agent numbered from 1)."""
        return {"round": self.round, "agent": self.agent + 1, "text": self.text}


@dataclass
class EpisodeState:
    """What every agent can observe at the start of a step (full observability).

    ``positions[i]`` is agent i's cell (meaningless once ``active[i]`` is False);
    ``remaining`` lists the unclaimed goals in letter order; ``targets`` holds
    each active agent's target from the previous step (or -1), and
    ``provisional`` the round-1 choices of the two-round protocol (or None).
    ``moves[i]`` are agent i's moves by name, ``trail[i]`` its cells so far
    (start first), ``choices[i]`` its resolved targets per ranking step and
    ``answers[i]`` its own answers per ranking step: ``(t, first choice or -1,
    explanation or None)``. ``exchange``: protocol negotiate's messages of the current ranking step, in
    round and agent order (empty outside that protocol; set by :func:`goalassign.execution.negotiation.negotiate`).
    """

    scenario: Scenario
    distances: Distances
    t: int
    positions: np.ndarray
    active: np.ndarray
    remaining: list[int]
    targets: np.ndarray
    provisional: np.ndarray | None = None
    moves: list[list[str]] = field(default_factory=list)
    choices: list[list[int]] = field(default_factory=list)
    trail: list[list[tuple[int, int]]] = field(default_factory=list)
    answers: list[list[tuple[int, int, str | None]]] = field(default_factory=list)
    exchange: list[Message] = field(default_factory=list)

    @property
    def active_agents(self) -> list[int]:
        return np.flatnonzero(self.active).tolist()

    def key(self) -> tuple[int, bytes]:
        """Identifies what a step's agents observe (t, active positions, remaining goals): a cache key."""
        return self.t, self.positions[self.active].tobytes() + np.asarray(self.remaining).tobytes()

    def matrix(self) -> np.ndarray:
        """Current distances, active agents (rows, index order) x remaining goals (columns)."""
        goals = np.asarray(self.remaining, dtype=np.int64)
        pos = self.positions[self.active]
        # One gather of the (goal, cell) pairs, not a copy of every remaining goal's whole field first.
        return np.ascontiguousarray(self.distances.fields[goals[:, None], pos[:, 0], pos[:, 1]].T)


@dataclass
class AgentView:
    """One agent's view: its index (0-based; agent number ``index + 1``) and the shared state.

    With ``information="restricted"`` the view exposes only the agent's own
    position and distance row; :meth:`team_matrix` then raises.
    """

    index: int
    state: EpisodeState
    information: Information = "full"

    @property
    def position(self) -> tuple[int, int]:
        r, c = self.state.positions[self.index]
        return int(r), int(c)

    @property
    def remaining(self) -> list[int]:
        return self.state.remaining

    def own_distances(self) -> np.ndarray:
        """Distances from this agent's cell to each remaining goal (UNREACHABLE = -1)."""
        r, c = self.position
        return self.state.distances.fields[self.state.remaining, r, c]

    def team_matrix(self) -> np.ndarray:
        """Current active-agents x remaining-goals distances (full information only)."""
        if self.information != "full":
            raise PermissionError("team_matrix() is not observable under restricted information")
        return self.state.matrix()

    def row_in_team(self) -> int:
        """This agent's row in :meth:`team_matrix` (its rank among active agents)."""
        return int(np.count_nonzero(self.state.active[: self.index]))

    def by_distance(self, goals: Sequence[int] | None = None) -> list[int]:
        """Goals (default: remaining) sorted by (current distance, letter); unreachable last."""
        goals = [int(g) for g in (self.state.remaining if goals is None else goals)]
        if not goals:
            return []
        r, c = self.position
        far = 1 << 62
        d = self.state.distances.fields[goals, r, c].tolist()
        keyed = sorted((far if x == UNREACHABLE else x, g) for x, g in zip(d, goals, strict=True))
        return [g for _, g in keyed]

    def own_first(self, goal: int) -> list[int]:
        """``goal`` first, then the other remaining goals in :meth:`by_distance` order."""
        return [goal, *(g for g in self.by_distance() if g != goal)]


@dataclass
class Ranking:
    """A policy's answer: goals in preference order, and how it was obtained.

    ``status``: how the answer was read (:data:`~goalassign.vocab.RankStatus`); ``reasoning`` and
    ``explanation``: an LLM answer's own fields (None when it gave none); ``notes``: what was done to the
    answer (repairs, drops, fallbacks), in order.
    """

    goals: list[int]
    status: RankStatus = "ok"
    reasoning: str | None = None
    explanation: str | None = None
    notes: tuple[str, ...] = ()


@dataclass
class EpisodeContext:
    """Handed to :meth:`Policy.start` once per episode."""

    scenario: Scenario
    distances: Distances
    seed: int
    world_id: str = ""
    trial: int = 0


@dataclass(frozen=True)
class Neighbour:
    """One of an agent's four moves this step (navigation ``llm``).

    ``blocked``: None when the move is legal, else why not (``"obstacle"``, ``"off the grid"``,
    ``"agent N"``: occupied at the start of the step). ``distance``: BFS steps from the cell to the
    agent's target (None: unreachable, or the move is blocked).
    """

    move: str
    cell: tuple[int, int]
    blocked: str | None
    distance: int | None

    @property
    def legal(self) -> bool:
        return self.blocked is None


def bfs_move(neighbours: Sequence[Neighbour]) -> str:
    """The reference rule's move: the legal neighbour nearest the target (ties up, down, left, right),
    even if farther than the agent's cell; ``stay`` when no legal neighbour can reach the target."""
    best: Neighbour | None = None
    for nb in neighbours:
        if nb.legal and nb.distance is not None and (best is None or nb.distance < (best.distance or 0)):
            best = nb
    return "stay" if best is None else best.move


@dataclass(frozen=True)
class MoveQuery:
    """What one agent's move decision sees this step (navigation ``llm``; built by the execution side,
    answered by :meth:`goalassign.policies.base.Policy.choose_moves`).

    ``agent`` is 0-based; ``target`` the goal it walks toward (-1: none, it explores), at
    ``target_cell``; ``distance`` its BFS steps from ``cell`` down the field it walks (None:
    unreachable); ``neighbours`` its four moves in up, down, left, right order, with their legality;
    ``window`` the square of cells around it, the highest row first, one symbol per cell (``Y``: the
    agent, ``x``: off the grid, ``?``: not seen, an agent's number, ``#``: an obstacle, a free goal's
    letter, ``.``: free); ``recent`` its last moves (at most five), oldest first.
    """

    agent: int
    t: int
    size: int
    cell: tuple[int, int]
    target: int
    target_cell: tuple[int, int] | None
    distance: int | None
    view_radius: int | None
    neighbours: tuple[Neighbour, ...]
    window: tuple[tuple[str, ...], ...]
    recent: tuple[str, ...]

    def legal(self, move: str | None) -> bool:
        """Whether ``move`` (a move word, or None: unparsable) is legal: ``stay`` always is."""
        if move is None:
            return False
        if move == "stay":
            return True
        return any(nb.move == move and nb.legal for nb in self.neighbours)
