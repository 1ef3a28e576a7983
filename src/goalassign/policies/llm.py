"""LLM agents: each agent asks a language model to rank the unclaimed goals.

Per agent and call: the prompt template (``paper``, ``informed``, ``compact`` or a file)
rendered from the agent's view, optionally the labeled grid image, sent as one
user message to the backend (``openai``: any OpenAI-compatible endpoint;
``llama-cpp``: an embedded GGUF model). The answer is parsed into a ranking
(``ok`` / ``repaired`` / ``fallback`` / ``truncated``, see
:mod:`goalassign.llm.parse`); no answer text stops a run. A request that fails
for good (after retries) is never turned into a result: the step raises
:class:`LLMRequestError` and the episode is an error, which a rerun retries. A
misconfiguration (unknown model, bad key, an endpoint that cannot be reached
at an episode's first call) raises :class:`~goalassign.errors.InputError`,
which stops a run.

The agents of one step ask in parallel (a thread pool of ``concurrency``
workers; calls to an embedded model are serialised). Answers are cached
(:mod:`goalassign.llm.cache`), every call is recorded (``records()``: one typed
:class:`~goalassign.llm.callrecord.ModelCall` per call; JSONL under
``Runtime.records_dir`` with images once under ``images/<sha256>.png``).

Defaults: template ``paper``, distances shown, no image, others' targets from
the previous step (their provisional choices under the two-round protocol),
memory on, seed = the episode's seed, the template's decoding
(:mod:`goalassign.llm.decoding`: the paper's free text at temperature 1e-7
with no token cap for ``paper``), concurrency 4 (openai) or 1.

``stats()``: ``calls`` (real model calls), ``cache_hits``, ``errors``,
``retries``, ``adapted`` (calls whose parameters the endpoint made us change),
``prompt_tokens`` and ``completion_tokens`` (of every answer of
the episode, cached or not, so a rerun reports the same numbers),
``cost_usd`` (their estimated price; absent for models without a price) and
``llm_seconds`` (wall time of the real calls).
"""

from __future__ import annotations

import hashlib
import json
import re
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any, TypeVar

import numpy as np

from ..errors import InputError, RequestFailed
from ..llm.backends import (
    DEFAULT_MODEL,
    Backend,
    Request,
    make_backend,
    resolve_backend,
)
from ..llm.cache import Cache, cache_key
from ..llm.callrecord import ModelCall
from ..llm.calls import complete_cached
from ..llm.decoding import resolve_decoding
from ..llm.parse import parse_answer
from ..llm.pricing import cost_usd, load_prices, price_of
from ..llm.prompt import PromptOptions, answer_schema, build_prompt, load_template, user_message
from ..runtime import Runtime
from ..world import goal_label
from .base import AgentView, EpisodeContext, Policy, Ranking

if TYPE_CHECKING:
    from ..llm.prompt import PromptTemplate
    from ..navigation import MoveDecoding
    from ..spec import StrategySpec
    from ..vocab import CallKind


T = TypeVar("T")
R = TypeVar("R")


class LLMRequestError(RequestFailed):
    """A model request failed for good: the episode is an error, not a result."""


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", text).strip("_") or "world"


class LLMPolicy(Policy):
    """Goal rankings from a language model (see the module docstring).

    The other kinds of call (moves: :mod:`goalassign.navigation`; messages:
    :mod:`goalassign.negotiation`; log-probabilities: :mod:`goalassign.llm.logprobs`) go through
    the same public surface as the ranking calls: :meth:`call_record`, :meth:`call_seed`,
    :attr:`cache`, :meth:`map_agents` and :meth:`note`.
    """

    name = "llm"

    def __init__(self, spec: StrategySpec, runtime: Runtime | None = None, *, backend: Backend | None = None,
                 backoff: float = 1.0) -> None:
        super().__init__(information=spec.information)
        self.spec = spec
        self.runtime = runtime or Runtime()
        self.template = load_template(spec.template)
        #: Computed once: fingerprint() re-reads the template file, and every call record carries it.
        self.fingerprint = spec.fingerprint()
        self.backend_name = resolve_backend(spec.backend, spec.base_url)
        local = self.backend_name == "llama-cpp"
        self.options = PromptOptions(
            distances=True if spec.distances is None else spec.distances,
            image=bool(spec.image),
            others=spec.others or ("provisional" if spec.protocol == "two-round" else "previous"),
            memory=True if spec.memory is None else spec.memory,
            ranking=spec.resolved_ranking(),
            reference_defects=bool(spec.reference_defects),
        )
        if self.options.image and local and not self.runtime.dry_run:
            raise InputError("--image needs a vision model behind --backend openai; "
                             "the llama-cpp backend is text-only")
        self.decoding = resolve_decoding(spec, local=local)
        #: Navigation 'llm': how the move calls decode (goalassign.navigation).
        self.move_decoding: MoveDecoding | None = None
        if spec.navigation == "llm":
            from ..navigation import resolve_move_decoding

            self.move_decoding = resolve_move_decoding(spec, local=local)
        self.temperature = self.decoding.temperature
        self.max_tokens = self.decoding.max_tokens
        self.structured = self.decoding.structured
        self.concurrency = spec.concurrency or (1 if local else 4)
        self._backoff = backoff
        self._backend = backend
        self._owns_backend = backend is None
        self._cache: Cache | None = None
        self._pool: ThreadPoolExecutor | None = None
        self._prices = load_prices()
        self._records: list[ModelCall] = []
        self._file: IO[str] | None = None
        self._images: dict[bytes, tuple[bytes, str]] = {}
        self._saved: set[str] = set()

    @classmethod
    def from_spec(cls, spec: StrategySpec, runtime: Runtime | None = None) -> LLMPolicy:
        return cls(spec, runtime)

    # ----------------------------------------------------------------- lifecycle

    @property
    def backend(self) -> Backend:
        if self._backend is None:
            s = self.spec
            self._backend = make_backend(self.backend_name, base_url=s.base_url, model=s.model,
                                         api_key_env=s.api_key_env, model_path=s.model_path, n_ctx=s.n_ctx,
                                         timeout=s.timeout, max_retries=s.max_retries, backoff=self._backoff)
        return self._backend

    def start(self, ctx: EpisodeContext) -> None:
        super().start(ctx)
        self._close_file()
        self._records = []
        self._images = {}
        self.counters = {"calls": 0, "cache_hits": 0, "errors": 0, "retries": 0, "adapted": 0,
                         "prompt_tokens": 0, "completion_tokens": 0}
        if self.spec.navigation == "llm":  # counted by goalassign.navigation
            self.counters.update(nav_calls=0, invalid_moves=0)
        self._seconds = 0.0
        rt = self.runtime
        if rt.use_cache and not rt.dry_run and self._cache is None:
            self._cache = Cache(rt.cache_path)
        if rt.records_dir is not None:
            folder = Path(rt.records_dir)
            folder.mkdir(parents=True, exist_ok=True)
            name = f"{_slug(ctx.world_id or ctx.scenario.name)}-{_slug(self.spec.display_name)}-" \
                   f"{self.fingerprint}-t{ctx.trial}.jsonl"
            self._file = (folder / name).open("w", encoding="utf-8")

    def _close_file(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None

    def close(self) -> None:
        self._close_file()
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None
        if self._backend is not None and self._owns_backend:
            self._backend.close()
            self._backend = None  # a later start() makes a fresh one
        if self._cache is not None:
            self._cache.close()
            self._cache = None

    def records(self) -> list[ModelCall]:
        return list(self._records)

    def stats(self) -> dict[str, Any]:
        out: dict[str, Any] = dict(self.counters)
        out["llm_seconds"] = round(getattr(self, "_seconds", 0.0), 3)
        model = self.spec.model if self.backend_name == "openai" else "local"
        price = price_of(model or DEFAULT_MODEL, self.backend_name, self.spec.base_url, self._prices)
        cost = cost_usd(out.get("prompt_tokens", 0), out.get("completion_tokens", 0), price)
        if cost is not None:
            out["cost_usd"] = round(cost, 6)
        return out

    # ------------------------------------------------------------------- ranking

    def rank(self, view: AgentView) -> Ranking:
        return self.rank_many([view])[0]

    def rank_many(self, views: Sequence[AgentView]) -> list[Ranking]:
        if not views:
            return []
        image = self._image(views[0]) if self.options.image else None
        if not self.runtime.dry_run:
            _ = self.backend  # made here, once: the pool's threads would race to make one each
        results = self.map_agents(lambda v: self._ask(v, image), views)
        out = []
        failed = []
        for ranking, call in results:  # agent order: records are deterministic
            self.note(call)
            out.append(ranking)
            if call.error is not None:
                failed.append(call)
        if failed:
            first = failed[0]
            raise LLMRequestError(f"{len(failed)} request(s) failed at t={first.step} (agent {first.agent}, "
                                  f"{self.backend_name}): {first.error}")
        return out

    # ------------------------------------- shared by every call kind (rank, logprobs, move, message)

    @property
    def cache(self) -> Cache | None:
        """The answer cache of this policy's calls (None: caching off, a dry run, or before :meth:`start`)."""
        return self._cache

    def call_seed(self) -> int:
        """The seed every model call of the episode sends: ``llm_seed`` if the strategy sets one, else one
        derived from the episode's seed and trial (the same for every agent, step and call kind)."""
        if self.spec.llm_seed is not None:
            return int(self.spec.llm_seed)
        assert self.ctx is not None
        ss = np.random.SeedSequence([abs(int(self.ctx.seed)), int(self.ctx.trial), 7])
        return int(ss.generate_state(1)[0] % (2**31))

    def map_agents(self, fn: Callable[[T], R], items: Sequence[T]) -> list[R]:
        """``[fn(item) for item in items]``, in order; the calls run in parallel on the policy's thread
        pool (``concurrency`` workers, made at the first parallel call, shut down by :meth:`close`) unless
        there is one item or ``concurrency`` is 1. ``fn`` must not touch the counters or records: pass its
        results to :meth:`note` afterwards, on this thread."""
        if len(items) == 1 or self.concurrency == 1:
            return [fn(item) for item in items]
        if self._pool is None:
            self._pool = ThreadPoolExecutor(max_workers=self.concurrency, thread_name_prefix="llm")
        return list(self._pool.map(fn, items))

    def _random_goal(self, view: AgentView) -> list[int]:
        """The reference code's answer to a bad answer: one random unclaimed goal (seeded here)."""
        assert self.ctx is not None
        st = view.state
        ss = np.random.SeedSequence([abs(int(self.ctx.seed)), int(self.ctx.trial), 11, view.index, int(st.t),
                                     2 if st.provisional is not None else 1])
        rng = np.random.default_rng(ss)
        return [int(st.remaining[int(rng.integers(len(st.remaining)))])]

    def _image(self, view: AgentView) -> tuple[bytes, str]:
        """PNG and its sha256 of the current state (one per state, shared by the step's agents)."""
        from ..render import render_state, write_png

        st = view.state
        key = st.positions.tobytes() + st.active.tobytes() + np.asarray(st.remaining, dtype=np.int64).tobytes()
        hit = self._images.get(key)
        if hit is None:
            png = render_state(st.scenario, st.positions, st.active, st.remaining)
            hit = (png, hashlib.sha256(png).hexdigest())
            self._images = {key: hit}
        png, sha = hit
        if self.runtime.records_dir is not None and sha not in self._saved:
            path = Path(self.runtime.records_dir) / "images" / f"{sha}.png"
            if not path.exists():
                write_png(path, png)
            self._saved.add(sha)
        return hit

    def call_record(self, kind: CallKind, *, agent: int, step: int, round: int, parameters: Mapping[str, Any],
                    messages: list[dict[str, Any]], template: PromptTemplate | None = None) -> ModelCall:
        """The head of one call's record (who asked what): ``agent`` is 0-based here, a number from 1 in
        the record; ``parameters`` as recorded (no schema); ``template``: the prompt's (None for a
        message)."""
        ctx = self.ctx
        return ModelCall(kind=kind, world=ctx.world_id if ctx else "", trial=ctx.trial if ctx else 0,
                         strategy=self.spec.display_name, fingerprint=self.fingerprint, agent=agent + 1,
                         step=step, round=round, backend=self.backend_name, parameters=dict(parameters),
                         messages=tuple(messages), template=None if template is None else template.name,
                         template_sha=None if template is None else template.sha)

    def _ask(self, view: AgentView, image: tuple[bytes, str] | None) -> tuple[Ranking, ModelCall]:
        if self.spec.ranking_method == "logprobs":  # next-token probabilities of the letters, not an answer
            from ..llm.logprobs import ask_logprobs

            return ask_logprobs(self, view, image)
        st = view.state
        text = build_prompt(view, self.template, self.options)
        if self.spec.protocol == "negotiate":  # the step's messages, after the prompt
            from ..negotiation import exchange_section

            text += exchange_section(self, view)
        messages, shown = user_message(text, image)
        letters = [goal_label(g) for g in st.remaining]
        schema = None
        if self.structured != "none":
            # grammar-constrained (llama.cpp turns json_object + schema into a grammar): bound the free text
            grammar = self.structured == "json_object" or self.backend_name == "llama-cpp"
            budget = max(16, self.max_tokens - 24 - 4 * len(letters)) if grammar and self.max_tokens else None
            schema = answer_schema(letters, max_chars=budget, exact_items=grammar)
        seed = self.call_seed()
        params: dict[str, Any] = {"temperature": self.temperature, "seed": seed, "max_tokens": self.max_tokens,
                                  "structured": self.structured, "schema": schema}
        fallback = view.by_distance()
        bad_answer = self._random_goal(view) if self.decoding.on_bad_answer == "random" else None
        recorded = {k: v for k, v in params.items() if k != "schema"}
        if self.backend_name == "openai" and not self.runtime.dry_run:
            recorded.update(timeout=self.spec.timeout or 120.0,
                            max_retries=3 if self.spec.max_retries is None else self.spec.max_retries)
        call = self.call_record("rank", agent=view.index, step=int(st.t),
                                round=2 if st.provisional is not None else 1, parameters=recorded,
                                messages=[{"role": "user", "content": shown}], template=self.template)
        if self.runtime.dry_run:
            ranking = Ranking(fallback, "fallback", {"reasoning": None, "explanation": None, "notes": ["dry run"]})
            return ranking, call.dry(response=None).ranked(ranking)

        backend = self.backend
        ident = backend.identity()  # what answered (part of the cache key); never a secret
        key = cache_key(ident, params, messages)
        done = complete_cached(backend, self._cache, key, Request(messages, self.temperature, seed, self.max_tokens,
                                                                 schema, self.structured),
                               backend_name=self.backend_name)
        reply = done.reply
        if reply is not None:
            ranking = parse_answer(reply.text, st.remaining, len(st.scenario.goals), fallback,
                                   truncated=reply.finish_reason == "length", bad_answer=bad_answer)
        else:  # never used: rank_many raises LLMRequestError for this step
            ranking = Ranking(list(fallback), "fallback",
                              {"reasoning": None, "explanation": None, "notes": ["request failed"]})
        return ranking, call.answered(done, identity=ident, cache_key=key).ranked(ranking)

    def note(self, call: ModelCall) -> None:
        """Count one call record of any kind in the counters (``calls``, ``cache_hits``, ``errors``,
        ``adapted``, ``retries``, the tokens and ``llm_seconds``; nothing for a dry run), keep it for
        :meth:`records` and write it to the episode's JSONL file. Main thread only, in agent order."""
        if not call.dry_run:
            if call.cache_hit:
                self.count("cache_hits")
            elif call.response is not None or call.error is not None:
                self.count("calls")
            if call.error is not None:
                self.count("errors")
            if call.adapted:
                self.count("adapted")
            self.count("retries", call.retries)
            self.count("prompt_tokens", call.prompt_tokens)
            self.count("completion_tokens", call.completion_tokens)
            self._seconds += call.latency_s
        self._records.append(call)
        if self._file is not None:
            self._file.write(json.dumps(call.to_record(), ensure_ascii=False, sort_keys=True) + "\n")
            self._file.flush()
