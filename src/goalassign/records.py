"""The records an episode leaves: its steps, its LLM calls, the episode itself, and a worker's outcome.

One typed form per record, frozen, each with one ``to_row()`` that every
consumer writes from (the CLI's JSON, bench's ``episodes.csv``, the results
store's ``episodes`` and ``calls`` tables), so they cannot drift apart:

:class:`StepRecord`
    One ranking step: which agents ranked, where they stood, their rankings,
    the resolved targets. Agents and goals are 0-based indices here;
    :meth:`StepRecord.to_row` turns them into labels (agent numbers from "1",
    goal letters) for display and storage, :meth:`StepRecord.from_row` reads
    them back.
:class:`CallRecord`
    One LLM call: step, agent, model, status, cache hit, tokens, cost, latency,
    plus the call's full record as stored (prompt, response, parameters: the
    plain JSON of :meth:`goalassign.llm.callrecord.ModelCall.to_record`).
:class:`EpisodeRecord`
    One episode of one strategy on one world in one trial, with its steps and
    calls. :meth:`EpisodeRecord.to_row` is the flat row (scalar columns and the
    policy's scalar counters); :meth:`EpisodeRecord.to_json` the public JSON of
    ``goalassign simulate --json``.
:data:`TaskOutcome`
    What a runner worker hands the driver: :class:`EpisodeDone`,
    :class:`EpisodeFailed` (``fatal`` for a misconfiguration that stops the
    run) or :class:`TaskFailed` (a whole task died with its episodes).

Records hold plain Python values only (no numpy scalars), so they pickle across
processes and Ray workers and encode as JSON unchanged.
"""

from __future__ import annotations

import json
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field, fields
from typing import Any

from .llm.callrecord import ModelCall
from .world import goal_index, goal_label

Cell = tuple[int, int]


def plain(value: Any) -> Any:
    """``value`` as JSON-able plain data (numpy scalars and arrays, tuples and sets become int/float/list)."""
    out: Any = json.loads(json.dumps(value, default=_json_default))
    return out


def _json_default(o: Any) -> Any:
    import numpy as np

    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, tuple | set):
        return list(o)
    return str(o)


_SCALARS = (int, float, str, bool, type(None))


def _plain_dict(d: Mapping[str, Any]) -> dict[str, Any]:
    """``d`` as plain data; a copy when it already is (the usual case: counters), else :func:`plain`."""
    if all(type(v) in _SCALARS for v in d.values()) and all(type(k) is str for k in d):
        return dict(d)
    out: dict[str, Any] = plain(dict(d))
    return out


def _cells(path: Sequence[Sequence[Any]]) -> tuple[Cell, ...]:
    """A path as a tuple of ``(row, col)`` int pairs (as is when it already is one, checked on its first cell:
    a path comes from one source)."""
    if path and type(path[0]) is tuple and type(path[0][0]) is int and type(path[0][1]) is int:
        return tuple(path)  # type: ignore[arg-type]
    return tuple((int(c[0]), int(c[1])) for c in path)


def _label(g: int | None) -> str | None:
    return None if g is None or g < 0 else goal_label(g)


def _int(v: Any) -> int | None:
    return None if v is None else int(v)


def _float(v: Any) -> float | None:
    return None if v is None else float(v)


# ----------------------------------------------------------------------------- steps


@dataclass(frozen=True)
class StepRecord:
    """One ranking step. ``agents`` are 0-based and in ranking order; every other
    per-agent field lines up with them. Goals are 0-based, ``-1`` for none."""

    t: int
    agents: tuple[int, ...]
    positions: tuple[Cell, ...]
    rankings: tuple[tuple[int, ...], ...]
    targets: tuple[int, ...]
    status: tuple[str, ...]
    #: The model's free-text reasoning per agent (None where there was none).
    reasoning: tuple[str | None, ...] = ()
    #: Two-round protocol: the provisional (round-1 resolved) targets, and the round-1 rankings.
    provisional: tuple[int, ...] | None = None
    round1: tuple[tuple[int, ...], ...] | None = None
    #: Protocol negotiate: the step's broadcast messages before the ranking, in round and agent order,
    #: as ``(round (1-based), agent (0-based), text)``.
    messages: tuple[tuple[int, int, str], ...] = ()

    def to_row(self) -> dict[str, Any]:
        """The labelled form stored and printed: ``{"t", "positions": {"1": [r, c]}, "rankings": {"1": ["A"]},
        "targets": {"1": "A" | None}, "status", ["reasoning"], ["provisional", "round1"],
        ["messages": [{"round": 1, "agent": "1", "text": "goal B"}]]}`` (optional keys only when set, so the
        rows of earlier stores read back unchanged)."""
        num = [str(i + 1) for i in self.agents]
        row: dict[str, Any] = {
            "t": self.t,
            "positions": {a: [int(p[0]), int(p[1])] for a, p in zip(num, self.positions, strict=True)},
            "rankings": {a: [goal_label(g) for g in r] for a, r in zip(num, self.rankings, strict=True)},
            "targets": {a: _label(g) for a, g in zip(num, self.targets, strict=True)},
            "status": dict(zip(num, self.status, strict=True)),
        }
        notes = {a: why for a, why in zip(num, self.reasoning, strict=False) if why}
        if notes:
            row["reasoning"] = notes
        if self.provisional is not None:
            row["provisional"] = {a: _label(g) for a, g in zip(num, self.provisional, strict=True)}
            row["round1"] = {a: [goal_label(g) for g in r] for a, r in zip(num, self.round1 or (), strict=True)}
        if self.messages:
            row["messages"] = [{"round": r, "agent": str(a + 1), "text": text} for r, a, text in self.messages]
        return row

    @classmethod
    def from_row(cls, row: Mapping[str, Any]) -> StepRecord:
        """Read back :meth:`to_row`'s form (as stored; ``ValueError`` on anything else)."""
        if "t" not in row:
            raise ValueError("a step row has a 't'")
        keys = list(row.get("positions") or row.get("rankings") or row.get("targets") or {})
        agents = tuple(int(a) - 1 for a in keys)

        def per(name: str, conv: Any, default: Any) -> tuple[Any, ...]:
            d = row.get(name) or {}
            return tuple(conv(d[a]) if a in d else default for a in keys)

        goals = lambda labels: tuple(goal_index(x) for x in labels)  # noqa: E731
        provisional = row.get("provisional")
        return cls(
            t=int(row["t"]),
            agents=agents,
            positions=per("positions", lambda p: (int(p[0]), int(p[1])), (-1, -1)),
            rankings=per("rankings", goals, ()),
            targets=per("targets", lambda g: -1 if g is None else goal_index(g), -1),
            status=per("status", str, "ok"),
            reasoning=per("reasoning", lambda x: x, None),
            provisional=None if provisional is None else per("provisional",
                                                             lambda g: -1 if g is None else goal_index(g), -1),
            round1=None if provisional is None else per("round1", goals, ()),
            messages=tuple((int(m["round"]), int(m["agent"]) - 1, str(m["text"])) for m in row.get("messages") or ()),
        )

    def targets_by_agent(self) -> dict[int, int]:
        """0-based agent -> 0-based target (-1: none)."""
        return dict(zip(self.agents, self.targets, strict=True))


# ----------------------------------------------------------------------------- calls


@dataclass(frozen=True)
class CallRecord:
    """One LLM call of an episode: the ``calls`` table's columns and the full record.

    ``agent`` is 0-based (the row shows the agent number, ``agent + 1``); ``step``
    is the timestep the call ranked for.
    """

    world: str
    strategy: str
    trial: int
    seq: int
    step: int | None
    agent: int | None
    model: str | None
    status: str | None
    cached: bool | None
    prompt_tokens: int | None
    completion_tokens: int | None
    cost_usd: float | None
    latency_s: float | None
    #: The call's record as stored (prompt, response, parameters, ...), plain JSON data.
    record: Mapping[str, Any] = field(default_factory=dict)

    @classmethod
    def from_policy(cls, call: ModelCall, *, world: str, strategy: str, trial: int, seq: int) -> CallRecord:
        """From one typed record of :meth:`goalassign.policies.base.Policy.records` (its ``agent`` is
        0-based, as here); ``record`` is its :meth:`~goalassign.llm.callrecord.ModelCall.to_record`."""
        return cls(
            world=world, strategy=strategy, trial=trial, seq=seq, step=call.step, agent=call.agent,
            model=call.model, status=call.status, cached=call.cache_hit, prompt_tokens=call.prompt_tokens,
            completion_tokens=call.completion_tokens, cost_usd=None, latency_s=call.latency_s,
            record=plain(call.to_record()),
        )

    @classmethod
    def from_json(cls, record: Mapping[str, Any], *, world: str, strategy: str, trial: int,
                  seq: int) -> CallRecord:
        """From a call's record as plain JSON data (:meth:`ModelCall.to_record`'s keys ``step``, ``agent``
        (the stored number, from 1; made 0-based here), ``model``, ``status``, ``cache_hit``,
        ``prompt_tokens``, ``completion_tokens``, ``cost_usd``, ``latency_s``; any may be missing): a record
        read back from a store's ``calls`` table or a JSONL records file."""
        rec = plain(dict(record))
        agent = _int(rec.get("agent"))
        cached = rec.get("cache_hit")
        model = rec.get("model")
        status = rec.get("status")
        return cls(
            world=world, strategy=strategy, trial=trial, seq=seq, step=_int(rec.get("step")),
            agent=None if agent is None else agent - 1,
            model=None if model is None else str(model), status=None if status is None else str(status),
            cached=None if cached is None else bool(cached),
            prompt_tokens=_int(rec.get("prompt_tokens")), completion_tokens=_int(rec.get("completion_tokens")),
            cost_usd=_float(rec.get("cost_usd")), latency_s=_float(rec.get("latency_s")), record=rec,
        )

    def to_row(self) -> dict[str, Any]:
        """The ``calls`` table's row (``record`` as JSON text)."""
        return {
            "world": self.world, "strategy": self.strategy, "trial": self.trial, "seq": self.seq,
            "t": self.step, "agent": None if self.agent is None else self.agent + 1, "model": self.model,
            "status": self.status, "cached": None if self.cached is None else int(self.cached),
            "prompt_tokens": self.prompt_tokens, "completion_tokens": self.completion_tokens,
            "cost_usd": self.cost_usd, "latency_s": self.latency_s,
            "record": json.dumps(self.record, default=str),
        }


#: The ``calls`` table's columns, in :meth:`CallRecord.to_row` order.
CALL_COLUMNS: tuple[str, ...] = (
    "world", "strategy", "trial", "seq", "t", "agent", "model", "status", "cached", "prompt_tokens",
    "completion_tokens", "cost_usd", "latency_s", "record",
)


# ----------------------------------------------------------------------------- episode stats


class _Part:
    """A typed part of :class:`EpisodeStats`: its dataclass fields are its flat keys (``_prefix`` before each
    name), ``None`` fields in :data:`_OPTIONAL` left out of the flat form."""

    _prefix = ""
    _OPTIONAL: tuple[str, ...] = ()

    def to_dict(self) -> dict[str, Any]:
        return {self._prefix + f.name: getattr(self, f.name) for f in fields(self)  # type: ignore[arg-type]
                if not (f.name in self._OPTIONAL and getattr(self, f.name) is None)}

    @classmethod
    def keys(cls) -> tuple[str, ...]:
        return tuple(cls._prefix + f.name for f in fields(cls))  # type: ignore[arg-type]

    @classmethod
    def from_flat(cls, flat: Mapping[str, Any]) -> Any:
        """The part in ``flat`` (None unless every required key is there)."""
        required = [f for f in fields(cls) if f.name not in cls._OPTIONAL]  # type: ignore[arg-type]
        if not all(cls._prefix + f.name in flat for f in required):
            return None
        return cls(**{f.name: flat.get(cls._prefix + f.name) for f in fields(cls)})  # type: ignore[arg-type]


@dataclass(frozen=True)
class UsageStats(_Part):
    """An LLM policy's model use (:class:`goalassign.llm.session.ModelSession`'s counters): answers asked
    (``calls``) and read from the cache, failed requests, retries, requests whose parameters the endpoint made
    us change, tokens, seconds waited, and the cost where the model's price is known."""

    calls: int
    cache_hits: int
    errors: int
    retries: int
    adapted: int
    prompt_tokens: int
    completion_tokens: int
    llm_seconds: float | None = None
    cost_usd: float | None = None
    _OPTIONAL = ("llm_seconds", "cost_usd")


@dataclass(frozen=True)
class NavigationStats(_Part):
    """Navigation ``llm`` (the policy's move calls): move calls asked, and answers that were illegal or
    unparsable (each became a stay)."""

    nav_calls: int
    invalid_moves: int


@dataclass(frozen=True)
class NegotiationStats(_Part):
    """Protocol ``negotiate`` (:mod:`goalassign.execution.negotiation`): messages broadcast (one per agent and
    round) and their tokens."""

    messages: int
    message_tokens: int


@dataclass(frozen=True)
class DynamicStats(_Part):
    """A changing world's stats (:mod:`goalassign.execution.changes`): events applied, goals in all, goals
    served, service times (steps from a goal's appearance to its service; None when none was served) and goals
    served per 100 steps."""

    events: int
    goals_total: int
    goals_served: int
    service_mean: float | None
    service_max: int | None
    throughput_100: float


@dataclass(frozen=True)
class MapfStats(_Part):
    """Execution ``mapf``'s stats: the search nodes its planner expanded (flat key ``mapf_expanded``)."""

    expanded: int
    _prefix = "mapf_"


@dataclass(frozen=True)
class TaskPoolStats(_Part):
    """A lifelong task-pool episode's stats (:class:`goalassign.lifelong.LifelongStats`; flat keys
    ``pool_<field>``): tasks and errands finished, throughput (tasks finished per step), service times (steps
    from a task's reveal to its finish, None when none finished), agent-steps without a task, reassignments
    (``until-pickup``), the per-step check's conflicts, exact-solver fallbacks, the decentralized schedulers'
    messages and rounds, the wall-clock milliseconds per step (measured on the machine that ran it), the BFS
    fields computed, the pool's size and the horizon."""

    tasks_finished: int
    errands_finished: int
    throughput: float
    service_mean: float | None
    service_max: int | None
    idle_agent_steps: int
    reassignments: int
    conflicts: int
    fallbacks: int
    messages: int
    message_rounds: int
    step_ms_mean: float
    step_ms_max: float
    fields_computed: int
    size: int
    horizon: int
    _prefix = "pool_"


#: The typed parts after ``statuses``, in their flat order (``policy``'s own counters come after ``negotiation``).
_PARTS: tuple[tuple[str, type[_Part]], ...] = (
    ("usage", UsageStats), ("navigation", NavigationStats), ("negotiation", NegotiationStats),
    ("mapf", MapfStats), ("dynamic", DynamicStats), ("pool", TaskPoolStats),
)


@dataclass(frozen=True, eq=False)
class EpisodeStats(Mapping[str, Any]):
    """An episode's stats, in typed parts, each written by the layer that owns it.

    ``statuses``: how many rankings ended in each :data:`~goalassign.vocab.RankStatus` (execution);
    ``usage`` and ``navigation``: an LLM policy's model use and move calls (the policy); ``negotiation``:
    protocol negotiate's messages (execution); ``policy``: any other counters of the policy's own (the
    decentralized protocols' auction messages and rounds: :meth:`goalassign.policies.base.Policy.stats`);
    ``mapf`` and ``dynamic``: the execution model's and the changing world's; ``pool``: a lifelong task
    pool's (``horizon``, :class:`TaskPoolStats`). A part is None where it does not apply. As a mapping it is
    the flat, stored form (``status_<status>``, then usage, navigation, negotiation, the policy's counters,
    ``mapf_expanded``, the dynamic stats and the ``pool_*`` keys), which the CLI's JSON,
    bench's CSV and the store write.
    """

    statuses: Mapping[str, int] = field(default_factory=dict)
    usage: UsageStats | None = None
    navigation: NavigationStats | None = None
    negotiation: NegotiationStats | None = None
    policy: Mapping[str, Any] = field(default_factory=dict)
    mapf: MapfStats | None = None
    dynamic: DynamicStats | None = None
    #: A lifelong task pool's stats (``horizon``).
    pool: TaskPoolStats | None = None
    _flat: dict[str, Any] = field(init=False, repr=False, compare=False, default_factory=dict)

    def __post_init__(self) -> None:
        flat: dict[str, Any] = {f"status_{k}": int(v) for k, v in self.statuses.items()}
        for name, _ in _PARTS:
            if name == "mapf":
                flat.update(self.policy)
            part = getattr(self, name)
            if part is not None:
                flat.update(part.to_dict())
        object.__setattr__(self, "_flat", flat)

    def __getitem__(self, key: str) -> Any:
        return self._flat[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self._flat)

    def __len__(self) -> int:
        return len(self._flat)

    def to_dict(self) -> dict[str, Any]:
        """The flat form, as plain data."""
        return _plain_dict(self._flat)

    @classmethod
    def from_flat(cls, flat: Mapping[str, Any]) -> EpisodeStats:
        """Read the flat stored form back into its parts (an ``EpisodeStats`` as is): ``status_*`` keys are
        the statuses, each part's keys (all its required ones present) that part, every other key the
        policy's counters. ``EpisodeStats.from_flat(s.to_dict()) == s``."""
        if isinstance(flat, EpisodeStats):
            return flat
        statuses = {k[len("status_"):]: int(v) for k, v in flat.items() if k.startswith("status_")}
        parts: dict[str, Any] = {}
        taken: set[str] = set()
        for name, kind in _PARTS:
            part = kind.from_flat(flat)
            if part is not None:
                parts[name] = part
                taken.update(part.to_dict())
        policy = {k: v for k, v in flat.items() if not k.startswith("status_") and k not in taken}
        return cls(statuses=statuses, policy=policy, **parts)


# ----------------------------------------------------------------------------- episodes


@dataclass(frozen=True, kw_only=True)
class EpisodeRecord:
    """One episode: a strategy on a world in one trial, from simulation to the store and back.

    :func:`goalassign.execution.run_episode` returns it (``trial`` and ``seed`` as the
    caller ran it), the runner adds ``wall_s``, :meth:`goalassign.experiment.Store.add_episode`
    writes it and :meth:`~goalassign.experiment.Store.episodes` reads it back (with
    ``run_id`` and ``finished_at``; ``paths`` and ``steps`` only with ``heavy``;
    ``calls`` stay in the store's ``calls`` table). Agents and goals are 0-based
    everywhere: ``initial_targets`` uses -1 for none, ``arrivals`` / ``finished_on``
    None for an agent that never finished; :meth:`to_json` gives the public form
    (agent numbers from "1", goal letters). The record is frozen; its lists are
    the episode's own, not to be edited.
    """

    world: str
    strategy: str
    agents: int
    execution: str
    ranking: str
    makespan: int
    failed: bool
    collisions: int
    arrivals: list[int | None]
    finished_on: list[int | None]
    initial_targets: list[int]
    static_makespan: int | None
    optimal_makespan: int | None
    paths: list[list[Cell]] = field(default_factory=list)
    sum_of_costs: int | None = None
    #: One record per ranking step (with ``record_steps``).
    steps: list[StepRecord] = field(default_factory=list)
    #: Typed stats; as a mapping, their flat stored form.
    stats: EpisodeStats = field(default_factory=lambda: EpisodeStats())
    #: The LLM policy's model calls, one typed record each (empty for classical policies, and when read
    #: back from a store: its ``calls`` table holds them as :class:`CallRecord` rows).
    calls: list[ModelCall] = field(default_factory=list)
    error: str | None = None
    trial: int = 0
    seed: int | None = None
    wall_s: float | None = None
    #: Set when read from a store: the run that wrote it, and when (UTC, ISO 8601).
    run_id: int | None = None
    finished_at: str | None = None

    def call_records(self) -> tuple[CallRecord, ...]:
        """The episode's calls as rows of the store's ``calls`` table, numbered in call order."""
        return tuple(CallRecord.from_policy(c, world=self.world, strategy=self.strategy, trial=self.trial, seq=seq)
                     for seq, c in enumerate(self.calls))

    @classmethod
    def from_row(cls, row: Mapping[str, Any]) -> EpisodeRecord:
        """From a store's ``episodes`` row, its JSON columns decoded (``paths`` / ``steps`` may be absent)."""
        agents = int(row["agents"])
        return cls(
            world=str(row["world"]), strategy=str(row["strategy"]), agents=agents, execution=str(row["execution"]),
            ranking=str(row["ranking"]), makespan=int(row["makespan"]), failed=bool(row["failed"]),
            collisions=int(row["collisions"] or 0),
            arrivals=[_int(a) for a in row.get("arrivals") or [None] * agents],
            finished_on=[_int(g) for g in row.get("finished_on") or [None] * agents],
            initial_targets=[int(g) for g in row.get("initial_targets") or [-1] * agents],
            static_makespan=_int(row.get("static_makespan")), optimal_makespan=_int(row.get("optimal_makespan")),
            paths=[list(_cells(p)) for p in row.get("paths") or ()], sum_of_costs=_int(row.get("sum_of_costs")),
            steps=[StepRecord.from_row(s) for s in row.get("steps") or ()],
            stats=EpisodeStats.from_flat(row.get("stats") or {}), error=row.get("error"),
            trial=int(row.get("trial") or 0), seed=_int(row.get("seed")), wall_s=_float(row.get("wall_s")),
            run_id=_int(row.get("run_id")), finished_at=row.get("finished_at"),
        )

    def to_row(self) -> dict[str, Any]:
        """The flat row: scalar columns, then the stats' scalar counters (bench's ``episodes.csv``;
        the store's scalar columns are read from it)."""
        row: dict[str, Any] = {
            "world": self.world,
            "strategy": self.strategy,
            "trial": self.trial,
            "agents": self.agents,
            "execution": self.execution,
            "ranking": self.ranking,
            "makespan": self.makespan,
            "static_makespan": self.static_makespan,
            "optimal_makespan": self.optimal_makespan,
            "failed": self.failed,
            "collisions": self.collisions,
            "sum_of_costs": self.sum_of_costs,
        }
        for key, value in self.stats.items():
            if isinstance(value, int | float | str | bool) or value is None:
                row[key] = value
        return row

    def to_json(self, *, paths: bool = False, steps: bool = False) -> dict[str, Any]:
        """The public JSON of one episode (``goalassign simulate --json``): agent numbers from "1",
        goal letters; ``paths`` / ``steps`` add each agent's cells and each step's labelled record."""
        out: dict[str, Any] = {
            "world": self.world,
            "strategy": self.strategy,
            "execution": self.execution,
            "ranking": self.ranking,
            "agents": self.agents,
            "makespan": self.makespan,
            "failed": self.failed,
            "collisions": self.collisions,
            "static_makespan": self.static_makespan,
            "optimal_makespan": self.optimal_makespan,
            "sum_of_costs": self.sum_of_costs,
            "assignment": {str(i + 1): _label(g) for i, g in enumerate(self.initial_targets)},
            "finished_on": {str(i + 1): _label(g) for i, g in enumerate(self.finished_on)},
            "arrivals": {str(i + 1): a for i, a in enumerate(self.arrivals)},
        }
        out.update(self.stats.to_dict())
        if self.error:
            out["error"] = self.error
        if paths:
            out["paths"] = {str(i + 1): [list(c) for c in p] for i, p in enumerate(self.paths)}
        if steps:
            out["steps"] = [s.to_row() for s in self.steps]
        return out


# ----------------------------------------------------------------------------- worker outcomes


@dataclass(frozen=True)
class EpisodeDone:
    """An episode finished (its record carries trial, seed and wall time)."""

    record: EpisodeRecord


@dataclass(frozen=True)
class EpisodeFailed:
    """An episode raised; it stays pending. ``fatal``: a misconfiguration that stops the run."""

    name: str
    trial: int
    seed: int
    world: str
    error: str
    fatal: bool = False
    wall_s: float | None = None


@dataclass(frozen=True)
class TaskFailed:
    """A whole task died (a worker crashed): its ``episodes`` stay pending."""

    error: str
    episodes: int


#: What a runner worker hands its driver, one per episode (or one per lost task).
TaskOutcome = EpisodeDone | EpisodeFailed | TaskFailed
