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
import time
from functools import lru_cache
from importlib import resources
from typing import TYPE_CHECKING, Any

from ..errors import InputError
from ..state import AgentView, Ranking
from ..world import goal_label
from .backends import BackendError, LlamaCppBackend, OpenAIBackend, Reply
from .cache import cache_key
from .callrecord import ModelCall
from .calls import Completion
from .prompt import PromptTemplate, build_prompt, user_message

if TYPE_CHECKING:
    from ..policies.llm import LLMPolicy

#: Alternatives of the first token asked from the openai backend (OpenAI's maximum is 20).
TOP_LOGPROBS = 20
#: The file appended to every prompt of this method.
SUFFIX_FILE = "first-choice.j2"


@lru_cache(maxsize=1)
def suffix_template() -> PromptTemplate:
    """The appended lines (``templates/first-choice.j2``); its hash is part of the strategy's fingerprint."""
    text = resources.files("goalassign.llm").joinpath("templates", SUFFIX_FILE).read_text("utf-8")
    return PromptTemplate(SUFFIX_FILE, text)


def logprob_prompt(view: AgentView, template: PromptTemplate, opts: Any, exchange: str = "") -> str:
    """The agent's prompt (then ``exchange``: protocol negotiate's messages) with the first-choice lines
    appended; it ends in "your first choice is goal"."""
    from .prompt import prompt_variables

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


def ask_logprobs(policy: LLMPolicy, view: AgentView, image: tuple[bytes, str] | None) -> tuple[Ranking, ModelCall]:
    """One agent's ranking by next-token log-probabilities, and its call record (kind ``logprobs``)."""
    st = view.state
    exchange = ""
    if policy.spec.protocol == "negotiate":
        from ..negotiation import exchange_section

        exchange = exchange_section(policy, view)
    text = logprob_prompt(view, policy.template, policy.options, exchange)
    messages, shown = user_message(text, image)
    letters = [goal_label(g) for g in st.remaining]
    seed = policy.call_seed()
    params: dict[str, Any] = {"method": "logprobs", "temperature": 0.0, "seed": seed, "max_tokens": 1,
                              "top_logprobs": TOP_LOGPROBS if policy.backend_name == "openai" else None}
    fallback = view.by_distance()
    call = policy.call_record("logprobs", agent=view.index, step=int(st.t),
                              round=2 if st.provisional is not None else 1, parameters=params,
                              messages=[{"role": "user", "content": shown}], template=policy.template)
    if policy.runtime.dry_run:
        ranking = Ranking(fallback, "fallback", {"reasoning": None, "explanation": None, "notes": ["dry run"]})
        return ranking, call.dry(response=None).ranked(ranking)

    backend = policy.backend
    ident = backend.identity()
    key = cache_key(ident, params, messages)
    cache = policy.cache
    hit = cache.get(key) if cache is not None else None
    top: list[tuple[str, float]] | None = None
    meta: dict[str, Any] = {}
    error: str | None = None
    latency = 0.0
    if hit is not None and isinstance(hit.get("top_logprobs"), list):
        top = [(str(t), float(v)) for t, v in hit["top_logprobs"]]
        meta = {k: hit.get(k) for k in ("text", "model", "prompt_tokens", "completion_tokens")}
        meta["retries"] = 0
    else:
        hit = None
        t0 = time.perf_counter()
        try:
            if isinstance(backend, OpenAIBackend):
                top, meta = backend.top_logprobs(messages, seed, TOP_LOGPROBS)
            elif isinstance(backend, LlamaCppBackend):
                top, meta = backend.next_token_logprobs(messages, letters)
            else:
                raise BackendError(f"backend {policy.backend_name} cannot give log-probabilities",
                                   kind="unsupported", fatal=True)
        except BackendError as exc:
            if exc.fatal:
                raise InputError(f"LLM backend {policy.backend_name}: {exc}") from None
            error, meta = str(exc), {"retries": exc.retries}
        latency = time.perf_counter() - t0
        if top is not None and cache is not None:
            cache.put(key, {"top_logprobs": [[t, v] for t, v in top], "text": meta.get("text", ""),
                            "model": meta.get("model"), "prompt_tokens": meta.get("prompt_tokens", 0),
                            "completion_tokens": meta.get("completion_tokens", 0)})
    if top is not None:
        scores = letter_scores(top, letters)
        if scores:
            ranking = Ranking(rank_by_scores(scores, view), "ok",
                              {"reasoning": None, "explanation": None, "notes": []})
        else:
            ranking = Ranking(list(fallback), "fallback", {"reasoning": None, "explanation": None,
                                                           "notes": ["no free letter among the top tokens"]})
    else:  # never used: rank_many raises LLMRequestError for this step
        scores = {}
        ranking = Ranking(list(fallback), "fallback", {"reasoning": None, "explanation": None,
                                                       "notes": ["request failed"]})
    # One token was asked for, so the answer always stops at its cap ("length").
    reply = None if top is None else Reply(
        text=meta.get("text", ""), prompt_tokens=int(meta.get("prompt_tokens") or 0),
        completion_tokens=int(meta.get("completion_tokens") or 0), model=meta.get("model"),
        finish_reason="length")
    done = Completion(reply, error, int(meta.get("retries") or 0), latency, hit is not None)
    call = call.answered(done, identity=ident, cache_key=key).ranked(ranking)
    if top is not None:
        call = call.scored({lab: round(scores[lab], 6) if lab in scores else None for lab in letters})
    return ranking, call
