"""Protocol ``negotiate`` for LLM agents: the message calls and the exchange in the ranking prompt.

The execution side (:func:`goalassign.execution.negotiation.negotiate`) runs the rounds
and keeps the step's exchange in the episode state
(:attr:`goalassign.state.EpisodeState.exchange`);
:meth:`goalassign.policies.llm.LLMPolicy.messages` asks here. Each message is
one call through the policy's :class:`~goalassign.llm.session.ModelSession`
(``"kind": "message"``): ``templates/negotiate-message.j2`` (the world, the
agent's own view, the earlier rounds' messages) at the strategy's temperature
and seed, free text, capped at ``message_tokens`` (a capped message is still the
message: cached and reused), folded onto one line. A ranking prompt then shows
the whole exchange of the step (``templates/negotiate-exchange.j2``, appended by
:func:`exchange_section`). A dry run says the agent's nearest goal.
"""

from __future__ import annotations

from functools import lru_cache
from importlib import resources
from typing import TYPE_CHECKING, Any

from ..state import AgentView, Message
from ..world import goal_label
from .backends import Request
from .prompt import PromptOptions, PromptTemplate, prompt_variables

if TYPE_CHECKING:
    from .callrecord import ModelCall
    from .session import ModelSession

__all__ = ["ask_message", "exchange_section", "exchange_text", "one_line", "template"]

#: The templates of the protocol, part of a strategy's fingerprint.
TEMPLATES = ("negotiate-message.j2", "negotiate-exchange.j2")


@lru_cache(maxsize=4)
def template(name: str) -> PromptTemplate:
    """One of the protocol's templates (``llm/templates/<name>``)."""
    text = resources.files("goalassign.llm").joinpath("templates", name).read_text("utf-8")
    return PromptTemplate(name, text)


def exchange_text(exchange: list[Message]) -> str:
    """The exchange as lines ``round R, agent N: text``."""
    return "\n".join(f"round {m.round}, agent {m.agent + 1}: {m.text}" for m in exchange)


def _variables(view: AgentView, opts: PromptOptions, exchange: list[Message]) -> dict[str, Any]:
    out = prompt_variables(view, opts)
    out.update(exchange=[m.to_dict() for m in exchange], exchange_text=exchange_text(exchange))
    return out


def exchange_section(view: AgentView, opts: PromptOptions) -> str:
    """The exchange of the view's step as appended to a ranking prompt ("" when there is none)."""
    exchange = view.state.exchange
    if not exchange:
        return ""
    return template("negotiate-exchange.j2").render(_variables(view, opts, exchange))


def one_line(text: str) -> str:
    """``text`` folded onto one line (runs of whitespace as one space)."""
    return " ".join(text.split())


def ask_message(session: ModelSession, view: AgentView, opts: PromptOptions, *, temperature: float | None,
                round: int, rounds: int, cap: int) -> tuple[Message, ModelCall]:
    """One agent's message of negotiation round ``round`` (of ``rounds``), capped at ``cap`` tokens, from
    its model (earlier rounds: the view's exchange); and the call's record, not yet counted."""
    variables = _variables(view, opts, list(view.state.exchange))
    variables.update(negotiation_round=round, rounds=rounds, message_tokens=cap)
    messages = [{"role": "user", "content": template("negotiate-message.j2").render(variables)}]
    nearest = f"goal {goal_label(view.by_distance()[0])}" if view.remaining else "no goal"
    t = int(view.state.t)
    reply, call = session.ask("message", messages, Request(messages, temperature, session.seed, cap, None, "none"),
                              agent=view.index, step=t, round=round, dry=nearest, keep_truncated=True,
                              recorded_text=one_line)
    if call.dry_run:
        return Message(t, round, view.index, nearest, 0), call
    text = one_line(reply.text) if reply is not None else ""
    return Message(t, round, view.index, text, 0 if reply is None else int(reply.completion_tokens)), call
