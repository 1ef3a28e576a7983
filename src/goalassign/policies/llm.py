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

Every model call goes through the policy's
:class:`~goalassign.llm.session.ModelSession`: the agents of one step ask in
parallel (a thread pool of ``concurrency`` workers; calls to an embedded model
are serialised), answers are cached (:mod:`goalassign.llm.cache`), every call is
recorded (``records()``: one typed :class:`~goalassign.llm.callrecord.ModelCall`
per call; JSONL under ``Runtime.records_dir`` with images once under
``images/<sha256>.png``). Besides the rankings, the policy answers the other
questions execution asks of a :class:`~goalassign.policies.base.Policy`: the
negotiation messages (:meth:`LLMPolicy.declare`, :mod:`goalassign.llm.messages`)
and the moves under navigation ``llm`` (:meth:`LLMPolicy.choose_moves`,
:mod:`goalassign.llm.moves`).

Defaults: template ``paper``, distances shown, no image, others' targets from
the previous step (their provisional choices under the two-round protocol),
memory on, seed = the episode's seed, the template's decoding
(:mod:`goalassign.llm.decoding`: the paper's free text at temperature 1e-7
with no token cap for ``paper``), concurrency 4 (a remote backend) or 1 (a
local one).

``stats()``: ``calls`` (real model calls), ``cache_hits``, ``errors``,
``retries``, ``adapted`` (calls whose parameters the endpoint made us change),
``prompt_tokens`` and ``completion_tokens`` (of every answer of
the episode, cached or not, so a rerun reports the same numbers),
``cost_usd`` (their estimated price; absent for models without a price) and
``llm_seconds`` (wall time of the real calls).
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import InputError
from ..llm.answers import read_answer
from ..llm.backends import (
    DEFAULT_MAX_RETRIES,
    DEFAULT_MODEL,
    DEFAULT_TIMEOUT,
    Backend,
    Request,
    capabilities,
    make_backend,
    resolve_backend,
)
from ..llm.callrecord import ModelCall
from ..llm.decoding import resolve_decoding
from ..llm.messages import ask_message, exchange_section
from ..llm.moves import MoveDecoding, ask_move, resolve_move_decoding
from ..llm.pricing import cost_usd, load_prices, price_of
from ..llm.prompt import PromptOptions, answer_schema, build_prompt, load_template, user_message
from ..llm.session import COUNTERS, LLMRequestError, ModelSession, slug
from ..records import NavigationStats, UsageStats
from ..runtime import Runtime
from ..world import goal_label
from .base import AgentView, EpisodeContext, Message, MoveQuery, Policy, Ranking

if TYPE_CHECKING:
    from ..spec import StrategySpec

__all__ = ["LLMPolicy", "LLMRequestError"]


def _options(spec: StrategySpec) -> PromptOptions:
    """The prompt variants of ``spec``, defaults resolved."""
    return PromptOptions(
        distances=True if spec.distances is None else spec.distances,
        image=bool(spec.image),
        others=spec.others or ("provisional" if spec.protocol == "two-round" else "previous"),
        memory=True if spec.memory is None else spec.memory,
        ranking=spec.resolved_ranking(),
        reference_defects=bool(spec.reference_defects),
    )


class LLMPolicy(Policy):
    """Goal rankings, negotiation messages and moves from a language model (see the module docstring)."""

    name = "llm"

    def __init__(self, spec: StrategySpec, runtime: Runtime | None = None, *, backend: Backend | None = None,
                 backoff: float = 1.0, scope: str | None = None) -> None:
        super().__init__(information=spec.information)
        self.spec = spec
        self.runtime = runtime or Runtime()
        self.template = load_template(spec.template)
        #: Computed once: fingerprint() re-reads the template file, and every call record carries it.
        self.fingerprint = spec.fingerprint()
        self.backend_name = resolve_backend(spec.backend, spec.base_url)
        caps = capabilities(self.backend_name)
        self.options = _options(spec)
        if self.options.image and caps.local and not self.runtime.dry_run:
            raise InputError("--image needs a vision model behind --backend openai; "
                             f"the {self.backend_name} backend is text-only")
        self.decoding = resolve_decoding(spec, local=caps.local)
        #: Navigation 'llm': how the move calls decode (goalassign.llm.moves).
        self.move_decoding: MoveDecoding | None = None
        if spec.navigation == "llm":
            self.move_decoding = resolve_move_decoding(spec, local=caps.local)
        self.temperature = self.decoding.temperature
        self._moves = [0, 0]
        self.max_tokens = self.decoding.max_tokens
        self.structured = self.decoding.structured
        self.concurrency = spec.concurrency or (1 if caps.local else 4)
        self.session = ModelSession(backend_name=self.backend_name, make_backend=lambda: self._make_backend(backoff),
                                    runtime=self.runtime, strategy=spec.display_name, fingerprint=self.fingerprint,
                                    concurrency=self.concurrency, llm_seed=spec.llm_seed, backend=backend,
                                    scope=scope)
        #: The scope given; each episode adds the fingerprint and trial to it unless share_cache (start).
        self._scope = scope
        self._prices = load_prices()
        self._images: dict[bytes, tuple[bytes, str]] = {}
        self._saved: set[str] = set()

    @classmethod
    def from_spec(cls, spec: StrategySpec, runtime: Runtime | None = None) -> LLMPolicy:
        return cls(spec, runtime)

    # ----------------------------------------------------------------- lifecycle

    def _make_backend(self, backoff: float) -> Backend:
        s = self.spec
        return make_backend(self.backend_name, base_url=s.base_url, model=s.model, api_key_env=s.api_key_env,
                            model_path=s.model_path, n_ctx=s.n_ctx, timeout=s.timeout, max_retries=s.max_retries,
                            backoff=backoff)

    @property
    def backend(self) -> Backend:
        """The session's backend (made at the first use)."""
        return self.session.backend

    def start(self, ctx: EpisodeContext) -> None:
        super().start(ctx)
        self._images = {}
        # Independent calls, as the reference code made them: no two strategies and no two trials share a
        # cached answer (their requests can be byte-identical) unless the strategy sets share_cache.
        self.session.scope = self._scope if self.spec.share_cache else \
            "/".join(p for p in (self._scope, self.fingerprint, f"t{ctx.trial}") if p)
        self.session.start(ctx, f"{slug(self.spec.display_name)}-{self.fingerprint}")
        self._moves = [0, 0]  # move calls asked, illegal or unparsable answers (choose_moves)

    def close(self) -> None:
        self.session.close()

    def records(self) -> list[ModelCall]:
        return list(self.session.records)

    def usage(self) -> UsageStats:
        """The session's call counters, the seconds waited and the cost where the model's price is known."""
        c = self.session.counters
        price = price_of(self.spec.model or DEFAULT_MODEL, self.backend_name, self.spec.base_url, self._prices)
        cost = cost_usd(c["prompt_tokens"], c["completion_tokens"], price)
        return UsageStats(**{k: int(c[k]) for k in COUNTERS}, llm_seconds=round(self.session.seconds, 3),
                          cost_usd=None if cost is None else round(cost, 6))

    def navigation(self) -> NavigationStats | None:
        return NavigationStats(*self._moves) if self.spec.navigation == "llm" else None

    # ------------------------------------------------------------------- ranking

    def rank(self, view: AgentView) -> Ranking:
        return self.rank_many([view])[0]

    def rank_many(self, views: Sequence[AgentView]) -> list[Ranking]:
        if not views:
            return []
        image = self._image(views[0]) if self.options.image else None
        results = self.session.map(lambda v: self._ask(v, image), views)
        self.session.settle([call for _, call in results])  # agent order: records are deterministic
        return [ranking for ranking, _ in results]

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

    def _exchange(self, view: AgentView) -> str:
        """Protocol negotiate's messages of the view's step, as appended to its prompt ("" otherwise)."""
        return exchange_section(view, self.options) if self.spec.protocol == "negotiate" else ""

    def _schema(self, letters: list[str]) -> dict[str, Any] | None:
        """The answer's JSON schema (None: free text); under a grammar it binds the item count and the
        free text's length to the token cap."""
        if self.structured == "none":
            return None
        grammar = self.structured == "json_object" or self.session.capabilities.grammar
        budget = max(16, self.max_tokens - 24 - 4 * len(letters)) if grammar and self.max_tokens else None
        return answer_schema(letters, max_chars=budget, exact_items=grammar)

    def _transport(self) -> dict[str, Any]:
        """What a remote ranking call records beside its decoding: its timeout and retries."""
        if self.session.capabilities.local or self.runtime.dry_run:
            return {}
        return {"timeout": self.spec.timeout or DEFAULT_TIMEOUT,
                "max_retries": DEFAULT_MAX_RETRIES if self.spec.max_retries is None else self.spec.max_retries}

    def _ask(self, view: AgentView, image: tuple[bytes, str] | None) -> tuple[Ranking, ModelCall]:
        if self.spec.ranking_method == "logprobs":  # next-token probabilities of the letters, not an answer
            from ..llm.logprobs import ask_logprobs

            return ask_logprobs(self.session, view, self.template, self.options, image, self._exchange(view))
        st = view.state
        messages, shown = user_message(build_prompt(view, self.template, self.options) + self._exchange(view), image)
        letters = [goal_label(g) for g in st.remaining]
        seed = self.session.seed  # the reference decoding (template paper) records it and sends none
        request = Request(messages, self.temperature, seed if self.decoding.send_seed else None, self.max_tokens,
                          self._schema(letters), self.structured)
        recorded = self._transport() if self.decoding.send_seed else {**self._transport(), "seed_not_sent": seed}
        reply, call = self.session.ask("rank", messages, request, agent=view.index, step=int(st.t),
                                       round=2 if st.provisional is not None else 1, template=self.template,
                                       shown=[{"role": "user", "content": shown}], also_record=recorded)
        fallback = view.by_distance()
        if call.dry_run:
            ranking = Ranking(fallback, "fallback", notes=("dry run",))
        elif reply is not None:
            random_goal = self._random_goal(view) if st.remaining else []
            bad_answer = random_goal if self.decoding.on_bad_answer == "random" else None
            ranking = read_answer(self.spec.answers or "lenient", reply.text, st.remaining, len(st.scenario.goals),
                                  fallback, random_goal=random_goal[0] if random_goal else None,
                                  truncated=reply.finish_reason == "length", bad_answer=bad_answer)
        else:  # never used: rank_many raises LLMRequestError for this step
            ranking = Ranking(list(fallback), "fallback", notes=("request failed",))
        return ranking, call.ranked(ranking)

    # ------------------------------------------------------- negotiation and moves

    def declare(self, views: Sequence[AgentView], round: int, rounds: int, message_tokens: int) -> list[Message]:
        """One message per agent from its model, asked one after another in agent order; a request that
        fails for good stops the step (:class:`LLMRequestError`)."""
        out = []
        for view in views:
            message, call = ask_message(self.session, view, self.options, temperature=self.temperature,
                                        round=round, rounds=rounds, cap=message_tokens)
            self.session.settle([call], error_text=lambda c, _n: f"message request failed at t={c.step} "
                                f"(agent {c.agent + 1}, round {round}): {c.error}")
            out.append(message)
        return out

    def choose_moves(self, queries: Sequence[MoveQuery]) -> list[str]:
        """Each query's agent asks its model for a move (in parallel); an illegal or unparsable answer is a
        stay, counted in ``invalid_moves``; every call in ``nav_calls``."""
        dec = self.move_decoding
        if dec is None:
            raise TypeError("the strategy's navigation is not 'llm'")
        if not queries:
            return []
        results = self.session.map(lambda q: ask_move(self.session, q, dec, memory=self.options.memory), queries)
        out: list[str] = []
        calls = []
        for q, (move, call) in zip(queries, results, strict=True):  # agent order: records are deterministic
            legal = q.legal(move)
            calls.append(call.moved(move, legal))
            self._moves[0] += 1
            if call.error is None and not legal:
                self._moves[1] += 1
            out.append(move if legal and move is not None else "stay")
        self.session.settle(calls, what="move request")
        return out
