"""Protocol ``negotiate``: R rounds of broadcast messages before each ranking step.

Before every ranking step, ``rounds`` rounds run. In each, every active agent
writes one message, and the round's messages are broadcast to all agents in
agent order. The ranking then follows as in the one-round protocol (serial
dictatorship), and an LLM agent's ranking prompt shows the whole exchange of
the step (``templates/negotiate-exchange.j2``, appended to its prompt).

This module is the execution side: it runs the rounds, keeps the step's
exchange in the episode state (:attr:`goalassign.state.EpisodeState.exchange`,
which the ranking prompts read from the agent's view) and asks each round's
messages of the policy (:meth:`goalassign.policies.base.Policy.declare`).

LLM agents (:mod:`goalassign.llm.messages`)
    Each message is one model call: ``templates/negotiate-message.j2`` (the
    world, the agent's own view, the earlier rounds' messages) at the
    strategy's temperature and seed, free text, capped at ``message_tokens``
    (default 64), folded onto one line. Message calls are cached, recorded
    (``"kind": "message"``, status ``message``) and counted in ``calls`` and the
    token counts like ranking calls. The agents of a round ask one after
    another (in agent order), not in parallel.
Classical agents (declare-then-rank)
    Each agent broadcasts its current first choice (``"goal B"``, one token),
    from the ranking it would give now (asked between the policy's
    ``snapshot()`` and ``restore()``, so a random policy's stream is not
    advanced); the ranking itself is unchanged,
    so the assignment is the one-round protocol's and only the message budget
    differs. This is the counterpart that makes budgets comparable.

Every episode counts ``messages`` (one per agent and round) and
``message_tokens`` (the messages' completion tokens; 1 per declaration) on
the same footing as the auction's and CBAA's message counts.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ..state import AgentView, Message

if TYPE_CHECKING:
    from .episode import Episode

__all__ = ["Message", "negotiate"]


def negotiate(ep: Episode, agents: list[int], rounds: int, message_tokens: int) -> list[Message]:
    """Run the rounds of one ranking step for the active ``agents``; returns the exchange (also the
    episode state's ``exchange`` from now until the next negotiation)."""
    policy = ep.policy
    st = ep.state
    exchange: list[Message] = []
    st.exchange = exchange
    for r in range(1, rounds + 1):
        bel = ep.beliefs
        views = [AgentView(i, st if bel is None else bel.state_for(i, st), policy.information) for i in agents]
        said = policy.declare(views, r, rounds, message_tokens)
        exchange.extend(said)
        ep.messages += len(agents)
        ep.message_tokens += sum(m.tokens for m in said)
    return exchange
