"""One model call's record: :class:`ModelCall`, typed, with one :meth:`ModelCall.to_record`.

Every model call of an episode leaves one: a ranking call
(:mod:`goalassign.policies.llm`), a ranking read from log-probabilities
(:mod:`goalassign.llm.logprobs`), a move call (:mod:`goalassign.llm.moves`)
and a negotiation message (:mod:`goalassign.llm.messages`). Every call is made
by :meth:`goalassign.llm.session.ModelSession.ask`, which makes the record's
head (who asked what: :class:`ModelCall` with the kind, agent, step, round,
parameters and messages) and fills it; the call site finishes it with the
builders, each returning a new record: :meth:`ModelCall.dry` (a dry run: no
model asked), :meth:`ModelCall.answered` (what the cached completion gave),
:meth:`ModelCall.ranked` (the ranking parsed from it),
:meth:`ModelCall.scored` (the letters' log-probabilities) and
:meth:`ModelCall.moved` (the move and its legality). The session counts it
(``ModelSession.settle``), ``Policy.records()`` returns it,
:class:`goalassign.records.CallRecord` stores it.

:meth:`ModelCall.to_record` is the plain JSON data of the JSONL records file
and of the results store's ``calls.record`` column, with the keys these have
always had (stores written before the records were typed read the same).
Keys every record has: ``world``, ``trial``, ``strategy``, ``fingerprint``,
``agent`` (the agent's number, from 1: the record's ``agent + 1``), ``step``, ``round``, ``backend``,
``parameters``, ``messages``, ``response``, ``status``, ``error``,
``prompt_tokens``, ``completion_tokens``, ``latency_s``, ``retries``,
``cache_hit``. The others, by kind:

========================== ==========================================================
key                        present in
========================== ==========================================================
``kind``                   move and message calls (a ranking call has none)
``template``,              rank, logprobs and move calls
``template_sha``
``ranking_method``         logprobs calls (``"logprobs"``)
``dry_run``                dry runs (``true``)
``model``, ``identity``,   calls that asked a model (not dry runs)
``cache_key``
``base_url``               those of them, except messages, whose backend has one
``response_model``,        those of them, except messages
``finish_reason``
``adapted``                rank and move calls whose parameters the endpoint made us change
``ranking``                rank and logprobs calls (goal letters)
``reasoning``,             rank and logprobs calls that asked a model
``explanation``
``logprobs``               logprobs calls (letter -> log-probability; null in a dry run
                           or a failed request)
``move``, ``legal``        move calls
``notes``                  every call except messages
========================== ==========================================================
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any, Literal

from ..vocab import CallKind, RankStatus
from ..world import goal_label

if TYPE_CHECKING:
    from ..state import Ranking
    from .calls import Completion

__all__ = ["CallStatus", "ModelCall"]

#: What a call's answer was: a ranking's status (:data:`goalassign.vocab.RankStatus`), a legal move,
#: an illegal or unparsable one (a stay), a message.
CallStatus = RankStatus | Literal["move", "invalid_move", "message"]


@dataclass(frozen=True)
class ModelCall:
    """One model call: who asked what (the head), what answered, what it gave (see the module docstring)."""

    kind: CallKind
    #: The episode: world id, trial, strategy name and fingerprint.
    world: str
    trial: int
    strategy: str
    fingerprint: str
    #: The agent, 0-based, as in every in-memory record (:class:`goalassign.records.CallRecord`,
    #: ``StepRecord.agents``); the stored and shown forms number it from 1 (:meth:`to_record`).
    agent: int
    #: The timestep the call was asked at.
    step: int
    #: Ranking round (2: the two-round protocol's second), negotiation round (from 1), 1 for a move.
    round: int
    backend: str
    #: Decoding parameters as recorded (temperature, seed, max_tokens, ...; no schema).
    parameters: Mapping[str, Any]
    #: The chat messages sent (an image as ``{"type": "image", "path": ...}``), plain JSON data.
    messages: tuple[Mapping[str, Any], ...]
    #: The prompt template and its hash (None: a message call, whose record has none).
    template: str | None = None
    template_sha: str | None = None
    #: A dry run: the prompt was built, no model asked.
    dry_run: bool = False
    #: What answered (the backend's identity, part of the cache key; never a secret); None in a dry run.
    identity: Mapping[str, Any] | None = None
    model: str | None = None
    cache_key: str | None = None
    #: The answer text (None: the request failed, or a dry run of a ranking).
    response: str | None = None
    response_model: str | None = None
    finish_reason: str | None = None
    #: Parameters the endpoint made us change: name -> value sent (None: dropped).
    adapted: Mapping[str, Any] = field(default_factory=dict)
    #: The request's error after its retries (the episode is then an error, never a result).
    error: str | None = None
    retries: int = 0
    cache_hit: bool = False
    prompt_tokens: int = 0
    completion_tokens: int = 0
    #: Seconds the request took (0 for a cache hit and a dry run), rounded to 0.1 ms.
    latency_s: float = 0.0
    status: CallStatus | None = None
    #: Notes on the answer (a repair, "dry run", an illegal move); None for a message call.
    notes: tuple[str, ...] | None = None
    #: Rank and logprobs calls: the ranking (goal letters), the model's reasoning and explanation.
    ranking: tuple[str, ...] = ()
    reasoning: str | None = None
    explanation: str | None = None
    #: Logprobs calls: each free letter's log-probability (None: not among the top tokens).
    logprobs: Mapping[str, float | None] | None = None
    #: Move calls: the parsed move (None: unparsable) and whether it was legal.
    move: str | None = None
    legal: bool | None = None

    # ------------------------------------------------------------------ builders

    def dry(self, *, response: str | None, notes: tuple[str, ...] | None = None) -> ModelCall:
        """The record of a dry run: nothing asked, nothing spent (a message's status is ``message``)."""
        return replace(self, dry_run=True, response=response, notes=notes, status=self._own_status())

    def answered(self, done: Completion, *, identity: Mapping[str, Any], cache_key: str,
                 response: str | None = None) -> ModelCall:
        """The record filled from one completion (:func:`goalassign.llm.calls.complete_cached`).

        ``response``: the text to record when the call keeps another form of the reply's text (a
        message, folded onto one line); by default the reply's text. A message keeps no
        ``adapted`` (as its records never had); its status is ``message``.
        """
        reply = done.reply
        return replace(
            self, status=self._own_status(), identity=dict(identity), model=identity.get("model"), cache_key=cache_key,
            response=None if reply is None else (reply.text if response is None else response),
            response_model=None if reply is None else reply.model,
            finish_reason=None if reply is None else reply.finish_reason,
            adapted=dict(reply.adapted) if reply is not None and reply.adapted and self.kind != "message" else {},
            error=done.error, retries=int(done.retries), cache_hit=bool(done.cache_hit),
            prompt_tokens=0 if reply is None else int(reply.prompt_tokens),
            completion_tokens=0 if reply is None else int(reply.completion_tokens),
            latency_s=round(done.latency, 4),
        )

    def _own_status(self) -> CallStatus | None:
        """A message's status, known before its answer (the others' come from the answer)."""
        return "message" if self.kind == "message" else self.status

    def ranked(self, ranking: Ranking) -> ModelCall:
        """The record with the ranking it gave (goal letters), its status, notes, reasoning and explanation."""
        return replace(self, ranking=tuple(goal_label(g) for g in ranking.goals), status=ranking.status,
                       notes=ranking.notes, reasoning=ranking.reasoning, explanation=ranking.explanation)

    def scored(self, logprobs: Mapping[str, float | None]) -> ModelCall:
        """The record of a logprobs call with each free letter's log-probability (None: not in the top)."""
        return replace(self, logprobs=dict(logprobs))

    def moved(self, move: str | None, legal: bool) -> ModelCall:
        """The record of a move call with its parsed move and legality (an illegal or unparsable one noted)."""
        extra = () if legal else ((f"illegal move {move}",) if move is not None else ("unparsable move",))
        return replace(self, move=move, legal=legal, status="move" if legal else "invalid_move",
                       notes=(self.notes or ()) + extra)

    # ------------------------------------------------------------------ the stored form

    def to_record(self) -> dict[str, Any]:
        """The plain JSON data stored for this call (keys as in the module docstring's table)."""
        kind = self.kind
        asked = not self.dry_run
        ranks = kind in ("rank", "logprobs")
        out: dict[str, Any] = {}
        if kind in ("move", "message"):
            out["kind"] = kind
        out.update(world=self.world, trial=self.trial, strategy=self.strategy, fingerprint=self.fingerprint,
                   agent=self.agent + 1, step=self.step, round=self.round)
        if self.template is not None:
            out.update(template=self.template, template_sha=self.template_sha)
        out["backend"] = self.backend
        if kind == "logprobs":
            out["ranking_method"] = "logprobs"
        out.update(parameters=dict(self.parameters), messages=[dict(m) for m in self.messages])
        if self.dry_run:
            out["dry_run"] = True
        if asked:
            identity = dict(self.identity or {})
            out.update(model=self.model, identity=identity)
            if kind != "message" and "base_url" in identity:
                out["base_url"] = identity["base_url"]
        if self.adapted:
            out["adapted"] = dict(self.adapted)
        out["response"] = self.response
        if asked and kind != "message":
            out.update(response_model=self.response_model, finish_reason=self.finish_reason)
        if kind == "logprobs":
            out["logprobs"] = None if self.logprobs is None else dict(self.logprobs)
        if ranks:
            out["ranking"] = list(self.ranking)
            if asked:
                out.update(reasoning=self.reasoning, explanation=self.explanation)
        if kind == "move":
            out.update(move=self.move, legal=self.legal)
        out["status"] = self.status
        if self.notes is not None:
            out["notes"] = list(self.notes)
        out.update(error=self.error, prompt_tokens=self.prompt_tokens, completion_tokens=self.completion_tokens,
                   latency_s=self.latency_s, retries=self.retries, cache_hit=self.cache_hit)
        if asked:
            out["cache_key"] = self.cache_key
        return out
