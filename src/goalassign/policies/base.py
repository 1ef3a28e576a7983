"""The ranking-policy interface.

A policy sees one agent's :class:`AgentView` of the episode and returns a
:class:`Ranking`: every remaining goal, most preferred first. The simulator
asks all active agents of a step through :meth:`Policy.rank_many`, which a
policy may override to ask in parallel (LLM agents do).

The state a policy reads (:class:`EpisodeState`, :class:`AgentView`,
:class:`Ranking`, :class:`EpisodeContext`) lives in :mod:`goalassign.state`,
below the policies; this module re-exports it, so
``goalassign.policies.base.AgentView`` still works.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, ClassVar

from ..state import AgentView, EpisodeContext, EpisodeState, Ranking
from ..vocab import RANK_STATUSES, Information, RankStatus

if TYPE_CHECKING:
    from ..llm.callrecord import ModelCall

__all__ = ["RANK_STATUSES", "AgentView", "EpisodeContext", "EpisodeState", "Information", "Policy", "RankStatus",
           "Ranking"]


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

    def count(self, key: str, n: int = 1) -> None:
        self.counters[key] = self.counters.get(key, 0) + n

    def stats(self) -> dict[str, Any]:
        """Per-episode counters (LLM calls, tokens, messages, ...), merged into the result."""
        return dict(self.counters)

    def records(self) -> list[ModelCall]:
        """Per-call records of this episode, one typed :class:`~goalassign.llm.callrecord.ModelCall` per
        model call (LLM policies); empty for classical ones."""
        return []

    def close(self) -> None:
        """Release resources (clients, models)."""
