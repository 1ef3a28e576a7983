"""One model session: every model call of an LLM strategy goes through :meth:`ModelSession.ask`.

A :class:`ModelSession` owns what the calls of one strategy share: the
backend (made once, at the first call that asks a model), the answer cache
(:mod:`goalassign.llm.cache`), the call sink (the typed
:class:`~goalassign.llm.callrecord.ModelCall` records of the episode, their
counters and the episode's JSONL file), the seed every call sends and the
thread pool the agents of one step ask on.

Each kind of call (a ranking: :mod:`goalassign.policies.llm`; a ranking read
from log-probabilities: :mod:`goalassign.llm.logprobs`; a move:
:mod:`goalassign.llm.moves`; a negotiation message:
:mod:`goalassign.llm.messages`) builds its messages and its
:class:`~goalassign.llm.backends.Request`, then calls :meth:`ModelSession.ask`,
where alone the recipe lives: the call's record head, the dry run (no model
asked), the backend's identity, the cache key (:func:`key_parameters`, plus the
session's ``scope`` when it has one), the cached completion
(:func:`goalassign.llm.calls.complete_cached`) and the answered record. The
caller finishes the record with what it read from the reply and hands the
records of a step to :meth:`ModelSession.settle`, which counts and keeps them in
agent order and applies the failure rule: a request that failed for good raises
:class:`LLMRequestError` (the episode is an error, never a result).
"""

from __future__ import annotations

import json
import re
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any, TypeVar

import numpy as np

from ..errors import RequestFailed
from .backends import Backend, Reply, Request, capabilities
from .cache import Cache, cache_key
from .callrecord import ModelCall
from .calls import complete_cached

if TYPE_CHECKING:
    from ..runtime import Runtime
    from ..state import EpisodeContext
    from ..vocab import CallKind
    from .prompt import PromptTemplate

__all__ = ["LLMRequestError", "ModelSession", "key_parameters", "slug"]

T = TypeVar("T")
R = TypeVar("R")

#: The counters of every episode's model calls, in the order the stats show them.
COUNTERS = ("calls", "cache_hits", "errors", "retries", "adapted", "prompt_tokens", "completion_tokens")


class LLMRequestError(RequestFailed):
    """A model request failed for good: the episode is an error, not a result."""


def slug(text: str) -> str:
    """``text`` as a file name part (runs of other characters as ``_``; ``world`` when nothing is left)."""
    return re.sub(r"[^A-Za-z0-9._-]+", "_", text).strip("_") or "world"


def key_parameters(kind: CallKind, request: Request) -> dict[str, Any]:
    """The decoding parameters of a call of ``kind`` as its cache key holds them (and, less the schema,
    as its record shows them): ``method`` first for a logprobs call, ``kind`` first for a move or a
    message; a message has no structured output."""
    if kind == "logprobs":
        return {"method": "logprobs", "temperature": request.temperature, "seed": request.seed,
                "max_tokens": request.max_tokens, "top_logprobs": request.top_logprobs}
    out: dict[str, Any] = {} if kind == "rank" else {"kind": kind}
    out.update(temperature=request.temperature, seed=request.seed, max_tokens=request.max_tokens)
    if kind != "message":
        out.update(structured=request.structured, schema=request.schema)
    return out


def is_model_call(call: ModelCall) -> bool:
    """Whether ``call`` asked a model (counted in ``calls``): not a dry run, not a cache hit, and
    answered or failed."""
    return not call.dry_run and not call.cache_hit and (call.response is not None or call.error is not None)


class ModelSession:
    """Backend, cache, call sink, seed and thread pool of one LLM strategy (see the module docstring).

    ``make_backend`` makes the backend at the first call that asks a model (unless ``backend`` is
    given: then the caller owns it). ``scope``: mixed into every cache key (None: the keys are the
    strategy's own, the same in every run). ``llm_seed``: the seed every call sends (None: one
    derived from the episode's seed and trial).
    """

    def __init__(self, *, backend_name: str, make_backend: Callable[[], Backend], runtime: Runtime,
                 strategy: str, fingerprint: str, concurrency: int, llm_seed: int | None = None,
                 backend: Backend | None = None, scope: str | None = None) -> None:
        self.backend_name = backend_name
        self.capabilities = capabilities(backend_name)
        self.runtime = runtime
        self.strategy = strategy
        self.fingerprint = fingerprint
        self.concurrency = concurrency
        self.scope = scope
        self._llm_seed = llm_seed
        self._make_backend = make_backend
        self._backend = backend
        self._owns_backend = backend is None
        self._cache: Cache | None = None
        self._pool: ThreadPoolExecutor | None = None
        self._file: IO[str] | None = None
        self.ctx: EpisodeContext | None = None
        self.records: list[ModelCall] = []
        self.counters: dict[str, int] = dict.fromkeys(COUNTERS, 0)
        self.seconds = 0.0

    # ----------------------------------------------------------------- lifecycle

    @property
    def backend(self) -> Backend:
        """The backend (made at the first use)."""
        if self._backend is None:
            self._backend = self._make_backend()
        return self._backend

    @property
    def cache(self) -> Cache | None:
        """The answer cache (None: caching off, a dry run, or before :meth:`start`)."""
        return self._cache

    @property
    def dry_run(self) -> bool:
        return bool(self.runtime.dry_run)

    def start(self, ctx: EpisodeContext, records_name: str) -> None:
        """A new episode: fresh records and counters, the cache opened, the episode's JSONL file
        ``<records_dir>/<world>-<records_name>-t<trial>.jsonl`` opened when records are kept."""
        self._close_file()
        self.ctx = ctx
        self.records = []
        self.counters = dict.fromkeys(COUNTERS, 0)
        self.seconds = 0.0
        rt = self.runtime
        if rt.use_cache and not rt.dry_run and self._cache is None:
            self._cache = Cache(rt.cache_path)
        if rt.records_dir is not None:
            folder = Path(rt.records_dir)
            folder.mkdir(parents=True, exist_ok=True)
            name = f"{slug(ctx.world_id or ctx.scenario.name)}-{records_name}-t{ctx.trial}.jsonl"
            self._file = (folder / name).open("w", encoding="utf-8")

    def _close_file(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None

    def close(self) -> None:
        """Close the records file, the pool, the backend (if the session made it) and the cache."""
        self._close_file()
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None
        if self._backend is not None and self._owns_backend:
            self._backend.close()
            self._backend = None  # a later call makes a fresh one
        if self._cache is not None:
            self._cache.close()
            self._cache = None

    # ----------------------------------------------------------------- the calls

    @property
    def seed(self) -> int:
        """The seed every model call of the episode sends: ``llm_seed`` if the strategy sets one, else one
        derived from the episode's seed and trial (the same for every agent, step and call kind)."""
        if self._llm_seed is not None:
            return int(self._llm_seed)
        assert self.ctx is not None
        ss = np.random.SeedSequence([abs(int(self.ctx.seed)), int(self.ctx.trial), 7])
        return int(ss.generate_state(1)[0] % (2**31))

    def map(self, fn: Callable[[T], R], items: Sequence[T]) -> list[R]:
        """``[fn(item) for item in items]``, in order; the calls run in parallel on the session's thread
        pool (``concurrency`` workers, made at the first parallel call) unless there is one item or
        ``concurrency`` is 1. ``fn`` may call :meth:`ask`, never :meth:`settle`."""
        if not self.dry_run:
            _ = self.backend  # made here, once: the pool's threads would race to make one each
        if len(items) == 1 or self.concurrency == 1:
            return [fn(item) for item in items]
        if self._pool is None:
            self._pool = ThreadPoolExecutor(max_workers=self.concurrency, thread_name_prefix="llm")
        return list(self._pool.map(fn, items))

    def head(self, kind: CallKind, *, agent: int, step: int, round: int, parameters: Mapping[str, Any],
             messages: Sequence[Mapping[str, Any]], template: PromptTemplate | None) -> ModelCall:
        """The head of one call's record (who asked what); ``agent`` 0-based."""
        ctx = self.ctx
        return ModelCall(kind=kind, world=ctx.world_id if ctx else "", trial=ctx.trial if ctx else 0,
                         strategy=self.strategy, fingerprint=self.fingerprint, agent=agent,
                         step=step, round=round, backend=self.backend_name, parameters=dict(parameters),
                         messages=tuple(messages), template=None if template is None else template.name,
                         template_sha=None if template is None else template.sha)

    def ask(self, kind: CallKind, messages: list[dict[str, Any]], request: Request, *, agent: int, step: int,
            round: int = 1, template: PromptTemplate | None = None, shown: list[dict[str, Any]] | None = None,
            also_record: Mapping[str, Any] | None = None, dry: str | None = None,
            dry_notes: tuple[str, ...] | None = None, keep_truncated: bool = False,
            recorded_text: Callable[[str], str] | None = None) -> tuple[Reply | None, ModelCall]:
        """One model call of ``kind`` for agent ``agent`` (0-based) at ``step``: the reply (None: a dry run
        or a failed request) and its record, not yet counted (:meth:`settle` does).

        ``messages`` are sent, ``shown`` recorded (default: ``messages``); the record's parameters are
        :func:`key_parameters` less the schema, then ``also_record``. A dry run asks nothing and records
        ``dry`` as the response, with ``dry_notes``. ``keep_truncated``: a capped answer is the answer
        (cached, reused). ``recorded_text``: the form of the reply's text the record keeps.
        """
        params = key_parameters(kind, request)
        recorded = {k: v for k, v in params.items() if k != "schema"}
        if also_record:
            recorded.update(also_record)
        call = self.head(kind, agent=agent, step=step, round=round, parameters=recorded,
                         messages=messages if shown is None else shown, template=template)
        if self.dry_run:
            return None, call.dry(response=dry, notes=dry_notes)
        backend = self.backend
        ident = backend.identity()  # what answered (part of the cache key); never a secret
        key = cache_key(ident, params if self.scope is None else {**params, "scope": self.scope}, messages)
        done = complete_cached(backend, self._cache, key, request, backend_name=self.backend_name,
                               keep_truncated=keep_truncated)
        reply = done.reply
        text = None if reply is None or recorded_text is None else recorded_text(reply.text)
        answered = call.answered(done, identity=ident, cache_key=key, response=text)
        if self.runtime.calls is not None and is_model_call(answered):
            self.runtime.calls.add()  # seen at once by a run's progress line (the stats count it at settle)
        return reply, answered

    # ----------------------------------------------------------------- the sink

    def note(self, call: ModelCall) -> None:
        """Count one call record (``calls``, ``cache_hits``, ``errors``, ``adapted``, ``retries``, the tokens
        and the seconds; nothing for a dry run), keep it and write it to the episode's JSONL file."""
        if not call.dry_run:
            if call.cache_hit:
                self.count("cache_hits")
            elif is_model_call(call):
                self.count("calls")
            if call.error is not None:
                self.count("errors")
            if call.adapted:
                self.count("adapted")
            self.count("retries", call.retries)
            self.count("prompt_tokens", call.prompt_tokens)
            self.count("completion_tokens", call.completion_tokens)
            self.seconds += call.latency_s
        self.records.append(call)
        if self._file is not None:
            self._file.write(json.dumps(call.to_record(), ensure_ascii=False, sort_keys=True) + "\n")
            self._file.flush()

    def count(self, key: str, n: int = 1) -> None:
        self.counters[key] = self.counters.get(key, 0) + n

    def settle(self, calls: Sequence[ModelCall], what: str = "request",
               error_text: Callable[[ModelCall, int], str] | None = None) -> None:
        """Note ``calls`` (one step's, in agent order), then raise :class:`LLMRequestError` if any failed:
        ``"N <what>(s) failed at t=T (agent A, <backend>): <error>"`` of the first that did, or
        ``error_text(first, N)``."""
        failed = []
        for call in calls:
            self.note(call)
            if call.error is not None:
                failed.append(call)
        if failed:
            first = failed[0]
            if error_text is not None:
                raise LLMRequestError(error_text(first, len(failed)))
            raise LLMRequestError(f"{len(failed)} {what}(s) failed at t={first.step} (agent {first.agent + 1}, "
                                  f"{self.backend_name}): {first.error}")
