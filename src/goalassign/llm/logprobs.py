"""Rankings from log-probabilities: ``ranking_method: logprobs``.

Instead of asking the model to write a ranking, each agent's prompt (the
strategy's template, rendered as usual) gets the lines of
``templates/first-choice.j2`` appended, so that it ends in
"Agent N, your first choice is goal". One call per agent and ranking step then
reads the model's distribution over its **next token**:

``openai``
    ``max_tokens: 1, logprobs: true, top_logprobs: 20`` at temperature 0; the
    first token's top-k alternatives are matched to the free letters.
``llama-cpp``
    llama-cpp-python's own API: the chat prompt (the model's chat template,
    generation prompt added) is tokenized and evaluated, and the logits of the
    next token are read with ``llama_get_logits_ith``; every free letter gets
    the log-softmax value of its token. The evaluated prefix shared with the
    previous call (the template's static part, a step's shared world state) is
    kept in the KV cache and not evaluated again.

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
from .backends import (
    BackendError,
    LlamaCppBackend,
    OpenAIBackend,
    Reply,
    call_with_retries,
    is_retryable,
    is_unreachable,
)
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


# --------------------------------------------------------------------------- backends


def openai_top_logprobs(backend: OpenAIBackend, messages: list[dict[str, Any]], seed: int | None,
                        top_k: int = TOP_LOGPROBS) -> tuple[list[tuple[str, float]], dict[str, Any]]:
    """The first completion token's top-k ``(token, logprob)`` from an OpenAI-compatible endpoint.

    Retries and the unreachable-endpoint rule are those of :class:`OpenAIBackend`; so are the
    parameters it has learnt the endpoint rejects (``max_tokens``, ``temperature``, ``seed``).
    """
    unsupported = backend._unsupported
    kwargs: dict[str, Any] = {"model": backend.model, "messages": messages, "logprobs": True,
                              "top_logprobs": top_k}
    kwargs["max_completion_tokens" if "max_tokens" in unsupported else "max_tokens"] = 1
    if "temperature" not in unsupported:
        kwargs["temperature"] = 0.0
    if seed is not None and "seed" not in unsupported:
        kwargs["seed"] = seed

    def retryable(exc: BaseException) -> bool:
        return is_retryable(exc) and (backend.reached or not is_unreachable(exc))

    try:
        resp, retries, _ = call_with_retries(lambda: backend._client.chat.completions.create(**kwargs),
                                             max_retries=backend.max_retries, backoff=backend.backoff,
                                             retryable=retryable)
    except BackendError as exc:
        if not backend.reached and exc.__cause__ is not None and is_unreachable(exc.__cause__):
            raise BackendError(f"cannot reach the endpoint {backend.base_url}: {exc}", retries=exc.retries,
                               kind="unreachable", fatal=True) from exc.__cause__
        raise
    backend.reached = True
    try:
        choice = resp.choices[0]
        content = getattr(getattr(choice, "logprobs", None), "content", None) or []
        first = content[0] if content else None
        top = [(str(t.token), float(t.logprob)) for t in (first.top_logprobs or [])] if first is not None else []
        if first is not None and not top:  # an endpoint that gives the chosen token only
            top = [(str(first.token), float(first.logprob))]
        text = choice.message.content or ""
    except (AttributeError, IndexError, TypeError) as exc:
        raise BackendError(f"malformed logprobs response: {type(exc).__name__}: {exc}", retries=retries,
                           kind="malformed") from exc
    usage = getattr(resp, "usage", None)
    meta = {"text": text, "retries": retries, "model": getattr(resp, "model", None),
            "prompt_tokens": int(getattr(usage, "prompt_tokens", 0) or 0),
            "completion_tokens": int(getattr(usage, "completion_tokens", 0) or 0)}
    return top, meta


def _chat_prompt_tokens(llm: Any, messages: list[dict[str, Any]]) -> list[int]:
    """``messages`` formatted by the model's own chat template (generation prompt added), as tokens."""
    from llama_cpp.llama_chat_format import Jinja2ChatFormatter

    template = (llm.metadata or {}).get("tokenizer.chat_template")
    if not template:
        raise BackendError("the model file has no chat template (tokenizer.chat_template)", kind="unsupported",
                           fatal=True)
    eos, bos = llm.token_eos(), llm.token_bos()
    fmt = Jinja2ChatFormatter(template=template,
                              eos_token=llm._model.token_get_text(eos) if eos != -1 else "",
                              bos_token=llm._model.token_get_text(bos) if bos != -1 else "")
    result = fmt(messages=messages)  # type: ignore[arg-type]
    return list(llm.tokenize(result.prompt.encode("utf-8"), add_bos=not result.added_special, special=True))


def _letter_tokens(llm: Any, letters: list[str]) -> dict[str, list[int]]:
    """Single-token spellings of each letter (``"A"``, ``" A"``)."""
    out: dict[str, list[int]] = {}
    for lab in letters:
        ids = []
        for spelling in (lab, " " + lab):
            toks = llm.tokenize(spelling.encode("utf-8"), add_bos=False, special=False)
            if len(toks) == 1 and toks[0] not in ids:
                ids.append(int(toks[0]))
        out[lab] = ids
    return out


def next_token_logits(llm: Any, tokens: list[int]) -> Any:
    """Evaluate ``tokens`` (reusing the prefix already in the KV cache) and return the next token's logits."""
    import llama_cpp
    import numpy as np

    prefix = 0
    for a, b in zip(llm._input_ids.tolist(), tokens, strict=False):
        if a != b:
            break
        prefix += 1
    prefix = min(prefix, len(tokens) - 1)  # evaluate at least one token: its logits are the answer
    if prefix > 0 and llm._ctx.kv_cache_seq_rm(-1, prefix, -1):
        llm.n_tokens = prefix
    else:
        llm.reset()
    llm.eval(tokens[llm.n_tokens:])
    ptr = llama_cpp.llama_get_logits_ith(llm.ctx, -1)
    return np.ctypeslib.as_array(ptr, shape=(llm.n_vocab(),)).astype(np.float64)


def llama_letter_logprobs(backend: LlamaCppBackend, messages: list[dict[str, Any]],
                          letters: list[str]) -> tuple[list[tuple[str, float]], dict[str, Any]]:
    """Every free letter's next-token log-probability from the embedded model (``(letter, logprob)``)."""
    import numpy as np

    llm = backend._llm
    with backend._lock:
        try:
            tokens = _chat_prompt_tokens(llm, messages)
            if len(tokens) >= backend.n_ctx:
                raise BackendError(f"prompt of {len(tokens)} tokens exceeds n_ctx {backend.n_ctx}",
                                   kind="ValueError")
            logits = next_token_logits(llm, tokens)
            ids = _letter_tokens(llm, letters)
        except (ValueError, RuntimeError) as exc:
            raise BackendError(f"{type(exc).__name__}: {exc}", kind=type(exc).__name__) from exc
    top = float(logits.max())
    logz = top + float(np.log(np.exp(logits - top).sum()))
    pairs = [(lab, float(logits[i]) - logz) for lab in letters for i in ids[lab]]
    best = int(logits.argmax())
    text = llm.detokenize([best]).decode("utf-8", errors="replace")
    return pairs, {"text": text, "retries": 0, "model": backend.model, "prompt_tokens": len(tokens),
                   "completion_tokens": 1}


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
                top, meta = openai_top_logprobs(backend, messages, seed)
            elif isinstance(backend, LlamaCppBackend):
                top, meta = llama_letter_logprobs(backend, messages, letters)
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
