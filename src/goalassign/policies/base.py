"""The ranking-policy interface.

A policy sees one agent's :class:`AgentView` of the episode and returns a
:class:`Ranking`: every remaining goal, most preferred first. The simulator
asks all active agents of a step through :meth:`Policy.rank_many`, which a
policy may override to ask in parallel (LLM agents do).

Execution asks a policy two more things, both answered here for every
policy: the negotiation messages of a round (:meth:`Policy.declare`; the
default is the classical declare-then-rank: each agent's current first
choice, asked without advancing the policy's own state, which
:meth:`Policy.snapshot` and :meth:`Policy.restore` keep) and the moves under
navigation ``llm`` (:meth:`Policy.choose_moves`, which only model policies
answer).

The state a policy reads (:class:`EpisodeState`, :class:`AgentView`,
:class:`Ranking`, :class:`EpisodeContext`, :class:`Message`,
:class:`MoveQuery`) lives in :mod:`goalassign.state`,
below the policies; this module re-exports it, so
``goalassign.policies.base.AgentView`` still works.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, ClassVar

from ..state import (
    AgentView,
    EpisodeContext,
    EpisodeState,
    Message,
    MoveQuery,
    Neighbour,
    Ranking,
    bfs_move,
)
from ..vocab import RANK_STATUSES, Information, RankStatus
from ..world import goal_label

if TYPE_CHECKING:
    from ..llm.callrecord import ModelCall
    from ..records import NavigationStats, UsageStats

__all__ = ["RANK_STATUSES", "AgentView", "EpisodeContext", "EpisodeState", "Information", "Message", "MoveQuery",
           "Neighbour", "Policy", "RankStatus", "Ranking", "bfs_move"]


class Policy:
    """Base class of ranking policies. Subclasses implement :meth:`rank`."""

    #: The policy's name (a :data:`goalassign.vocab.PolicyName` for the registered ones). How a
    #: strategy ranks and executes when it does not say is :data:`goalassign.vocab.POLICY_DEFAULTS`.
    name: ClassVar[str] = "policy"

    def __init__(self, information: Information = "full") -> None:
        self.information: Information = information
        self.ctx: EpisodeContext | None = None
        self.counters: dict[str, int] = {}

    def start(self, ctx: EpisodeContext) -> None:
        """Called once at the start of an episode."""
        self.ctx = ctx
        self.counters = {}

    def rank(self, view: AgentView) -> Ranking:
        raise NotImplementedError

    def rank_many(self, views: Sequence[AgentView]) -> list[Ranking]:
        """Rank for several agents of the same step (override to run them concurrently)."""
        return [self.rank(v) for v in views]

    def snapshot(self) -> Any:
        """The policy's own state that ranking advances (the counters here; a subclass with more state,
        such as a random stream or a per-state cache, adds its own), for :meth:`restore`."""
        return dict(self.counters)

    def restore(self, saved: Any) -> None:
        """Put back the state :meth:`snapshot` saved."""
        self.counters.clear()
        self.counters.update(saved)

    def declare(self, views: Sequence[AgentView], round: int, rounds: int, message_tokens: int) -> list[Message]:
        """Each agent's message of negotiation round ``round`` (of ``rounds``, at most ``message_tokens``
        tokens each), in the order of ``views``; the step's earlier messages are in the views'
        ``state.exchange``.

        The default is declare-then-rank: each agent broadcasts its current first choice (``"goal B"``,
        one token; ``"no goal"``) from the ranking it would give now, asked between :meth:`snapshot` and
        :meth:`restore`, so that the ranking that follows is the one-round protocol's.
        """
        saved = self.snapshot()
        try:
            rankings = self.rank_many(views)
        finally:
            self.restore(saved)
        return [Message(int(v.state.t), round, v.index, f"goal {goal_label(a.goals[0])}" if a.goals else "no goal", 1)
                for v, a in zip(views, rankings, strict=True)]

    def choose_moves(self, queries: Sequence[MoveQuery]) -> list[str]:
        """Navigation ``llm``: the move word (``up``, ``down``, ``left``, ``right``, ``stay``; an illegal one
        already turned into ``stay``) of each query's agent. Only model policies choose moves."""
        raise TypeError(f"navigation 'llm' needs an LLM policy, not {self.name!r}")

    def count(self, key: str, n: int = 1) -> None:
        self.counters[key] = self.counters.get(key, 0) + n

    def stats(self) -> dict[str, Any]:
        """The policy's own per-episode counters (the decentralized protocols' auction messages and rounds),
        the ``policy`` part of the episode's :class:`~goalassign.records.EpisodeStats`."""
        return dict(self.counters)

    def usage(self) -> UsageStats | None:
        """A model policy's use of its model this episode (None: the policy asks no model)."""
        return None

    def navigation(self) -> NavigationStats | None:
        """A model policy's move calls this episode (None: it chooses no moves)."""
        return None

    def records(self) -> list[ModelCall]:
        """Per-call records of this episode, one typed :class:`~goalassign.llm.callrecord.ModelCall` per
        model call (LLM policies); empty for classical ones."""
        return []

    def close(self) -> None:
        """Release resources (clients, models)."""
