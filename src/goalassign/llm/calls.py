"""One text completion through the answer cache: the step every kind of LLM call shares.

A ranking call (:mod:`goalassign.policies.llm`), a move call
(:mod:`goalassign.navigation`) and a negotiation message
(:mod:`goalassign.negotiation`) each build their own prompt and record, then
ask here: a cached answer is reused (latency 0), otherwise the backend is asked
and its answer stored. A truncated answer (``finish_reason: length``) is never
reused nor stored, unless the call caps its tokens on purpose
(``keep_truncated``: a message of at most ``message_tokens`` tokens). A request
that fails after its retries is an error in the :class:`Completion`, never a
reply; an unreachable endpoint (a fatal backend error) is an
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


def complete_cached(backend: Backend, cache: Cache | None, key: str, request: Request, *, backend_name: str,
                    keep_truncated: bool = False) -> Completion:
    """The answer to ``request`` under cache ``key`` (see the module docstring)."""
    hit = cache.get(key) if cache is not None else None
    if hit is not None and hit.get("finish_reason") == "length" and not keep_truncated:
        hit = None  # a truncated answer is never an answer to reuse
    if hit is not None:
        return Completion(_reply_of(hit), None, 0, 0.0, True)
    t0 = time.perf_counter()
    try:
        reply = backend.complete(request)
    except BackendError as exc:
        if exc.fatal:
            raise InputError(f"LLM backend {backend_name}: {exc}") from None
        return Completion(None, str(exc), exc.retries, time.perf_counter() - t0, False)
    latency = time.perf_counter() - t0
    if cache is not None and (keep_truncated or reply.finish_reason != "length"):
        cache.put(key, {"text": reply.text, "prompt_tokens": reply.prompt_tokens,
                        "completion_tokens": reply.completion_tokens, "model": reply.model,
                        "finish_reason": reply.finish_reason})
    return Completion(reply, None, reply.retries, latency, False)
