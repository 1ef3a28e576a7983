"""Rankings from log-probabilities: ``ranking_method: logprobs``.

Instead of asking the model to write a ranking, each agent's prompt (the
strategy's template, rendered as usual) gets the lines of
``templates/first-choice.j2`` appended, so that it ends in
"Agent N, your first choice is goal". One call per agent and ranking step then
reads the model's distribution over its **next token**:

``openai``
    ``max_tokens: 1, logprobs: true, top_logprobs: 20`` at temperature 0; the
    first token's top-k alternatives are matched to the free letters
    (:meth:`~goalassign.llm.backends.OpenAIBackend.top_logprobs`).
``llama-cpp``
    llama-cpp-python's own API: the chat prompt (the model's chat template,
    generation prompt added) is tokenized and evaluated, and the logits of the
    next token are read with ``llama_get_logits_ith``; every free letter gets
    the log-softmax value of its token. The evaluated prefix shared with the
    previous call (the template's static part, a step's shared world state) is
    kept in the KV cache and not evaluated again
    (:meth:`~goalassign.llm.backends.LlamaCppBackend.next_token_logprobs`).

A letter's score adds up the probabilities of its spellings (``"A"`` and
``" A"``; whitespace stripped, upper case only). The ranking is the free goals
by score, highest first; a letter absent from the returned top-k gets the lowest
score, and equal scores are broken by distance, then letter (the Greedy order),
so a model that says nothing about the letters ranks like Greedy. Status ``ok``
when at least one free letter was scored, else ``fallback`` (the distance
order). The call costs a prompt and one completion token, is deterministic, and
works on models too small to write JSON. Answers are cached like generated ones
(the key includes the method and the top-k).
"""

from __future__ import annotations

import math
from functools import lru_cache
from importlib import resources
from typing import TYPE_CHECKING

from ..state import AgentView, Ranking
from ..world import goal_label
from .backends import Request
from .prompt import PromptOptions, PromptTemplate, build_prompt, prompt_variables, user_message

if TYPE_CHECKING:
    from .callrecord import ModelCall
    from .session import ModelSession

#: The file appended to every prompt of this method.
SUFFIX_FILE = "first-choice.j2"


@lru_cache(maxsize=1)
def suffix_template() -> PromptTemplate:
    """The appended lines (``templates/first-choice.j2``); its hash is part of the strategy's fingerprint."""
    text = resources.files("goalassign.llm").joinpath("templates", SUFFIX_FILE).read_text("utf-8")
    return PromptTemplate(SUFFIX_FILE, text)


def logprob_prompt(view: AgentView, template: PromptTemplate, opts: PromptOptions, exchange: str = "") -> str:
    """The agent's prompt (then ``exchange``: protocol negotiate's messages) with the first-choice lines
    appended; it ends in "your first choice is goal"."""
    body = build_prompt(view, template, opts)
    return body + exchange + suffix_template().render(prompt_variables(view, opts)).rstrip()


def letter_scores(top: list[tuple[str, float]], letters: list[str]) -> dict[str, float]:
    """Log-probability of each free letter among ``(token, logprob)`` alternatives (absent letters left out).

    Spellings of one letter (``"A"``, ``" A"``, ``"A\\n"``) add their probabilities.
    """
    wanted = set(letters)
    out: dict[str, float] = {}
    for token, lp in top:
        key = token.strip()
        if key in wanted and math.isfinite(lp):
            out[key] = lp if key not in out else _logaddexp(out[key], lp)
    return out


def _logaddexp(a: float, b: float) -> float:
    hi, lo = max(a, b), min(a, b)
    return hi + math.log1p(math.exp(lo - hi))


def rank_by_scores(scores: dict[str, float], view: AgentView) -> list[int]:
    """The free goals by score (highest first); absent letters last; ties by (distance, letter)."""
    order = view.by_distance()
    place = {g: i for i, g in enumerate(order)}
    return sorted(order, key=lambda g: (-scores.get(goal_label(g), -math.inf), place[g]))


# --------------------------------------------------------------------------- the policy's branch


def scored_ranking(top: list[tuple[str, float]] | None, view: AgentView,
                   letters: list[str]) -> tuple[Ranking, dict[str, float]]:
    """The ranking read from the next token's alternatives ``top`` (None: the request failed) and the free
    letters' scores; the distance order (``fallback``) when no free letter is among them."""
    fallback = view.by_distance()
    if top is None:  # never used: rank_many raises LLMRequestError for this step
        return Ranking(list(fallback), "fallback", notes=("request failed",)), {}
    scores = letter_scores(top, letters)
    if scores:
        return Ranking(rank_by_scores(scores, view), "ok"), scores
    return Ranking(list(fallback), "fallback", notes=("no free letter among the top tokens",)), scores


def ask_logprobs(session: ModelSession, view: AgentView, template: PromptTemplate, opts: PromptOptions,
                 image: tuple[bytes, str] | None, exchange: str = "") -> tuple[Ranking, ModelCall]:
    """One agent's ranking by next-token log-probabilities, and its call record (kind ``logprobs``), not
    yet counted. ``exchange``: protocol negotiate's messages, appended to the prompt."""
    st = view.state
    messages, shown = user_message(logprob_prompt(view, template, opts, exchange), image)
    letters = [goal_label(g) for g in st.remaining]
    request = Request(messages, 0.0, session.seed, 1, logprobs_of=tuple(letters),
                      top_logprobs=session.capabilities.top_logprobs)
    reply, call = session.ask("logprobs", messages, request, agent=view.index, step=int(st.t),
                              round=2 if st.provisional is not None else 1, template=template,
                              shown=[{"role": "user", "content": shown}])
    if call.dry_run:
        ranking = Ranking(view.by_distance(), "fallback", notes=("dry run",))
        return ranking, call.ranked(ranking)
    top = None if reply is None else reply.top_logprobs
    ranking, scores = scored_ranking(top, view, letters)
    call = call.ranked(ranking)
    if top is not None:
        call = call.scored({lab: round(scores[lab], 6) if lab in scores else None for lab in letters})
    return ranking, call
