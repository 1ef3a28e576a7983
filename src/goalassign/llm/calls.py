"""One completion through the answer cache: the step every kind of model call shares.

:meth:`goalassign.llm.session.ModelSession.ask` asks here for every call (a
ranking, a move, a negotiation message, a ranking read from log-probabilities):
a cached answer is reused (latency 0), otherwise the backend is asked and its
answer stored. A truncated answer (``finish_reason: length``) is never reused
nor stored, unless the call caps its tokens on purpose (``keep_truncated``: a
message of at most ``message_tokens`` tokens). A log-probability request
(``Request.logprobs_of``) asks :meth:`~goalassign.llm.backends.Backend.first_token_logprobs`;
its answer (one token, so always ``length``) is cached with its alternatives
under ``top_logprobs``. A request that fails after its retries is an error in
the :class:`Completion`, never a reply; a fatal backend error (an unreachable
endpoint, one that before its first answer timed out on every attempt or broke
the bounds of :mod:`goalassign.llm.backends`, a bad key) is an
:class:`~goalassign.errors.InputError` naming the backend.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from ..errors import InputError
from .backends import BackendError, Reply, Request

if TYPE_CHECKING:
    from .backends import Backend
    from .cache import Cache

__all__ = ["Completion", "complete_cached"]


@dataclass(frozen=True)
class Completion:
    """What one cached call gave: the reply (None when the request failed), the error, retries, seconds
    spent on the request (0 for a cache hit) and whether the cache answered."""

    reply: Reply | None
    error: str | None
    retries: int
    latency: float
    cache_hit: bool


def _reply_of(hit: dict[str, Any]) -> Reply:
    return Reply(text=str(hit.get("text", "")), prompt_tokens=int(hit.get("prompt_tokens", 0)),
                 completion_tokens=int(hit.get("completion_tokens", 0)), model=hit.get("model"),
                 finish_reason=hit.get("finish_reason"))


def _logprob_reply_of(hit: dict[str, Any]) -> Reply:
    return Reply(text=hit.get("text") or "", prompt_tokens=int(hit.get("prompt_tokens") or 0),
                 completion_tokens=int(hit.get("completion_tokens") or 0), model=hit.get("model"),
                 finish_reason="length", top_logprobs=[(str(t), float(v)) for t, v in hit["top_logprobs"]])


def _cached(cache: Cache | None, key: str, request: Request, keep_truncated: bool) -> Reply | None:
    """The reusable cached answer to ``request`` under ``key``, or None."""
    hit = cache.get(key) if cache is not None else None
    if hit is None:
        return None
    if request.logprobs_of is not None:
        return _logprob_reply_of(hit) if isinstance(hit.get("top_logprobs"), list) else None
    if hit.get("finish_reason") == "length" and not keep_truncated:
        return None  # a truncated answer is never an answer to reuse
    return _reply_of(hit)


def _store(cache: Cache, key: str, reply: Reply, keep_truncated: bool) -> None:
    """Keep ``reply`` under ``key`` (a truncated text answer only when ``keep_truncated``)."""
    if reply.top_logprobs is not None:
        cache.put(key, {"top_logprobs": [[t, v] for t, v in reply.top_logprobs], "text": reply.text,
                        "model": reply.model, "prompt_tokens": reply.prompt_tokens,
                        "completion_tokens": reply.completion_tokens})
    elif keep_truncated or reply.finish_reason != "length":
        cache.put(key, {"text": reply.text, "prompt_tokens": reply.prompt_tokens,
                        "completion_tokens": reply.completion_tokens, "model": reply.model,
                        "finish_reason": reply.finish_reason})


def complete_cached(backend: Backend, cache: Cache | None, key: str, request: Request, *, backend_name: str,
                    keep_truncated: bool = False) -> Completion:
    """The answer to ``request`` under cache ``key`` (see the module docstring)."""
    hit = _cached(cache, key, request, keep_truncated)
    if hit is not None:
        return Completion(hit, None, 0, 0.0, True)
    t0 = time.perf_counter()
    try:
        reply = backend.complete(request) if request.logprobs_of is None else backend.first_token_logprobs(request)
    except BackendError as exc:
        if exc.fatal:
            raise InputError(f"LLM backend {backend_name}: {exc}") from None
        return Completion(None, str(exc), exc.retries, time.perf_counter() - t0, False)
    latency = time.perf_counter() - t0
    if cache is not None:
        _store(cache, key, reply, keep_truncated)
    return Completion(reply, None, reply.retries, latency, False)
