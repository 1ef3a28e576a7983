"""Ranking policies behind one interface (:class:`~goalassign.policies.base.Policy`).

``make_policy(spec)`` builds the policy a :class:`~goalassign.spec.StrategySpec` names.
"""

from __future__ import annotations

from importlib import import_module
from typing import TYPE_CHECKING

from .base import AgentView, EpisodeContext, EpisodeState, Policy, Ranking

if TYPE_CHECKING:
    from ..runtime import Runtime
    from ..spec import StrategySpec

#: policy name -> "module:Class" (imported on first use, so optional extras stay optional)
REGISTRY: dict[str, str] = {
    "greedy": "goalassign.policies.classical:Greedy",
    "random": "goalassign.policies.classical:RandomPolicy",
    "optimal": "goalassign.policies.classical:OptimalPolicy",
    "min-sum": "goalassign.policies.classical:MinSumPolicy",
    "llm": "goalassign.policies.llm:LLMPolicy",
    "auction": "goalassign.policies.decentralized:AuctionPolicy",
    "cbaa": "goalassign.policies.decentralized:CBAAPolicy",
    "bottleneck": "goalassign.policies.decentralized:BottleneckPolicy",
    "lorr-greedy": "goalassign.policies.lorr:LorrGreedy",
}


def policy_class(name: str) -> type[Policy]:
    try:
        target = REGISTRY[name]
    except KeyError:
        raise ValueError(f"unknown policy {name!r}; choose from {', '.join(REGISTRY)}") from None
    module, _, cls = target.partition(":")
    return getattr(import_module(module), cls)  # type: ignore[no-any-return,unused-ignore]


def make_policy(spec: StrategySpec, runtime: Runtime | None = None) -> Policy:
    """Instantiate the policy of ``spec``.

    A policy class may define ``from_spec(spec, runtime)`` to read its own
    options (LLM policies do); others get ``information`` only.
    """
    cls = policy_class(spec.policy)
    from_spec = getattr(cls, "from_spec", None)
    if from_spec is not None:
        return from_spec(spec, runtime)  # type: ignore[no-any-return,unused-ignore]
    return cls(information=spec.information)


__all__ = [
    "AgentView",
    "EpisodeContext",
    "EpisodeState",
    "Policy",
    "Ranking",
    "REGISTRY",
    "make_policy",
    "policy_class",
]
