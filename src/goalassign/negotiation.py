"""Protocol ``negotiate``: R rounds of broadcast messages before each ranking step.

Before every ranking step, ``rounds`` rounds run. In each, every active agent
writes one message, and the round's messages are broadcast to all agents in
agent order. The ranking then follows as in the one-round protocol (serial
dictatorship), and an LLM agent's ranking prompt shows the whole exchange of
the step (``templates/negotiate-exchange.j2``, appended to its prompt).

LLM agents
    Each message is one model call: ``templates/negotiate-message.j2`` (the
    world, the agent's own view, the earlier rounds' messages) at the
    strategy's temperature and seed, free text, capped at ``message_tokens``
    (default 64), folded onto one line. Message calls are cached, recorded
    (``"kind": "message"``, status ``message``) and counted in ``calls`` and the
    token counts like ranking calls. The agents of a round ask one after
    another (in agent order), not in parallel.
Classical agents (declare-then-rank)
    Each agent broadcasts its current first choice (``"goal B"``, one token),
    from the ranking it would give now (asked of a copy of the policy, so a
    random policy's stream is not advanced); the ranking itself is unchanged,
    so the assignment is the one-round protocol's and only the message budget
    differs. This is the counterpart that makes budgets comparable.

Every episode counts ``messages`` (one per agent and round) and
``message_tokens`` (the messages' completion tokens; 1 per declaration) on
the same footing as the auction's and CBAA's message counts.
"""

from __future__ import annotations

import copy
import weakref
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources
from typing import TYPE_CHECKING, Any

from .state import AgentView
from .world import goal_label

if TYPE_CHECKING:
    from .episode import Episode
    from .llm.prompt import PromptTemplate
    from .policies.base import Policy
    from .policies.llm import LLMPolicy

__all__ = ["Message", "current_exchange", "exchange_section", "negotiate"]


@dataclass(frozen=True)
class Message:
    """One broadcast message: timestep, round (1-based), agent (0-based), one line of text, its tokens."""

    t: int
    round: int
    agent: int
    text: str
    tokens: int

    def to_dict(self) -> dict[str, Any]:
        return {"round": self.round, "agent": self.agent + 1, "text": self.text}


#: The exchange of the current ranking step, per policy (what its ranking prompts show).
_EXCHANGES: weakref.WeakKeyDictionary[Policy, list[Message]] = weakref.WeakKeyDictionary()


def current_exchange(policy: Policy) -> list[Message]:
    """The messages of the policy's current ranking step (empty outside protocol negotiate)."""
    return _EXCHANGES.get(policy, [])


@lru_cache(maxsize=4)
def template(name: str) -> PromptTemplate:
    from .llm.prompt import PromptTemplate

    text = resources.files("goalassign.llm").joinpath("templates", name).read_text("utf-8")
    return PromptTemplate(name, text)


def exchange_text(exchange: list[Message]) -> str:
    return "\n".join(f"round {m.round}, agent {m.agent + 1}: {m.text}" for m in exchange)


def _variables(policy: LLMPolicy, view: AgentView, exchange: list[Message]) -> dict[str, Any]:
    from .llm.prompt import prompt_variables

    out = prompt_variables(view, policy.options)
    out.update(exchange=[m.to_dict() for m in exchange], exchange_text=exchange_text(exchange))
    return out


def exchange_section(policy: LLMPolicy, view: AgentView) -> str:
    """The exchange as appended to a ranking prompt ("" when there is none)."""
    exchange = current_exchange(policy)
    if not exchange:
        return ""
    return template("negotiate-exchange.j2").render(_variables(policy, view, exchange))


def _one_line(text: str) -> str:
    return " ".join(text.split())


def negotiate(ep: Episode, agents: list[int], rounds: int, message_tokens: int) -> list[Message]:
    """Run the rounds of one ranking step for the active ``agents``; returns the exchange."""
    from .policies.llm import LLMPolicy

    policy = ep.policy
    st = ep.state
    exchange: list[Message] = []
    _EXCHANGES[policy] = exchange
    for r in range(1, rounds + 1):
        bel = ep.beliefs
        views = [AgentView(i, st if bel is None else bel.state_for(i, st), policy.information) for i in agents]
        if isinstance(policy, LLMPolicy):
            said = _llm_messages(policy, views, list(exchange), r, rounds, message_tokens)
        else:
            said = [(f"goal {goal_label(a.goals[0])}" if a.goals else "no goal", 1)
                    for a in _probe(policy).rank_many(views)]
        for i, (text, tokens) in zip(agents, said, strict=True):
            exchange.append(Message(int(st.t), r, i, text, tokens))
        policy.count("messages", len(agents))
        policy.count("message_tokens", sum(n for _, n in said))
    return exchange


def _probe(policy: Policy) -> Policy:
    """A copy of a classical policy to ask for declarations: the policy's own state (a random stream,
    counters) is left as it was, so the ranking that follows is the one-round protocol's."""
    clone = copy.copy(policy)
    clone.__dict__ = {k: (v if k == "ctx" else copy.deepcopy(v)) for k, v in policy.__dict__.items()}
    return clone


def _llm_messages(policy: LLMPolicy, views: list[AgentView], exchange: list[Message], r: int, rounds: int,
                  cap: int) -> list[tuple[str, int]]:
    """One message per agent from the model (in agent order)."""
    out = []
    for view in views:
        text, tokens = _llm_message(policy, view, exchange, r, rounds, cap)
        out.append((text, tokens))
    return out


def _llm_message(policy: LLMPolicy, view: AgentView, exchange: list[Message], r: int, rounds: int,
                 cap: int) -> tuple[str, int]:
    from .llm.backends import Request
    from .llm.cache import cache_key
    from .llm.calls import complete_cached
    from .policies.llm import LLMRequestError

    variables = _variables(policy, view, exchange)
    variables.update(negotiation_round=r, rounds=rounds, message_tokens=cap)
    prompt = template("negotiate-message.j2").render(variables)
    messages = [{"role": "user", "content": prompt}]
    seed = policy.call_seed()
    params = {"kind": "message", "temperature": policy.temperature, "seed": seed, "max_tokens": cap}
    call = policy.call_record("message", agent=view.index, step=int(view.state.t), round=r, parameters=params,
                              messages=messages)
    if policy.runtime.dry_run:
        text = f"goal {goal_label(view.by_distance()[0])}" if view.remaining else "no goal"
        policy.note(call.dry(response=text))
        return text, 0
    backend = policy.backend
    ident = backend.identity()
    key = cache_key(ident, params, messages)
    # A message is capped at message_tokens on purpose: a truncated one is still the message.
    done = complete_cached(backend, policy.cache, key, Request(messages, policy.temperature, seed, cap, None, "none"),
                           backend_name=policy.backend_name, keep_truncated=True)
    reply = done.reply
    text = _one_line(reply.text) if reply is not None else ""
    call = call.answered(done, identity=ident, cache_key=key, response=text)
    policy.note(call)
    if call.error is not None:
        raise LLMRequestError(f"message request failed at t={call.step} (agent {call.agent}, "
                              f"round {r}): {call.error}")
    return text, 0 if reply is None else int(reply.completion_tokens)
