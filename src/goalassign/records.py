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
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from .llm.callrecord import ModelCall
from .world import goal_index, goal_label

if TYPE_CHECKING:
    from .execution import EpisodeResult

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
        ``prompt_tokens``, ``completion_tokens``, ``cost_usd``, ``latency_s``; any may be missing), as
        :meth:`EpisodeRecord.from_dict` gets them."""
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


def _call_record(call: ModelCall | Mapping[str, Any], *, world: str, strategy: str, trial: int,
                 seq: int) -> CallRecord:
    """A simulated episode's typed call record, or one in its stored form (plain JSON data, as
    :meth:`goalassign.execution.EpisodeResult.to_dict` and the store give it)."""
    if isinstance(call, ModelCall):
        return CallRecord.from_policy(call, world=world, strategy=strategy, trial=trial, seq=seq)
    return CallRecord.from_json(call, world=world, strategy=strategy, trial=trial, seq=seq)


#: The ``calls`` table's columns, in :meth:`CallRecord.to_row` order.
CALL_COLUMNS: tuple[str, ...] = (
    "world", "strategy", "trial", "seq", "t", "agent", "model", "status", "cached", "prompt_tokens",
    "completion_tokens", "cost_usd", "latency_s", "record",
)


# ----------------------------------------------------------------------------- episodes


@dataclass(frozen=True)
class EpisodeRecord:
    """One episode: a strategy on a world in one trial. Agents and goals are 0-based;
    ``initial_targets`` uses -1 for none, ``arrivals`` / ``finished_on`` None for an
    agent that never finished."""

    world: str
    strategy: str
    trial: int
    seed: int | None
    agents: int
    execution: str
    ranking: str
    makespan: int
    failed: bool
    collisions: int
    static_makespan: int | None
    optimal_makespan: int | None
    sum_of_costs: int | None
    initial_targets: tuple[int, ...]
    arrivals: tuple[int | None, ...]
    finished_on: tuple[int | None, ...]
    paths: tuple[tuple[Cell, ...], ...]
    steps: tuple[StepRecord, ...] = ()
    calls: tuple[CallRecord, ...] = ()
    #: The policy's counters (calls, tokens, answer statuses, messages, ...), plain JSON data.
    stats: Mapping[str, Any] = field(default_factory=dict)
    error: str | None = None
    wall_s: float | None = None

    @classmethod
    def from_result(cls, result: EpisodeResult, *, trial: int = 0, seed: int | None = None,
                    wall_s: float | None = None) -> EpisodeRecord:
        """The record of a simulated episode."""
        return cls._build(
            world=result.world, strategy=result.strategy, trial=trial, seed=seed, k=result.k,
            execution=result.execution, ranking=result.ranking, makespan=result.makespan, failed=result.failed,
            collisions=result.collisions, static_makespan=result.static_makespan,
            optimal_makespan=result.optimal_makespan, sum_of_costs=result.sum_of_costs,
            initial_targets=result.initial_targets, arrivals=result.arrivals, finished_on=result.finished_on,
            paths=result.paths, steps=tuple(result.step_records), calls=result.calls, stats=result.stats,
            error=result.error, wall_s=wall_s,
        )

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], *, trial: int = 0, seed: int | None = None,
                  wall_s: float | None = None) -> EpisodeRecord:
        """From :meth:`goalassign.execution.EpisodeResult.to_dict`'s form (steps in their labelled form)."""
        k = int(data["k"])
        return cls._build(
            world=data["world"], strategy=data["strategy"], trial=trial, seed=seed, k=k,
            execution=data["execution"], ranking=data["ranking"], makespan=data["makespan"],
            failed=data["failed"], collisions=data["collisions"], static_makespan=data.get("static_makespan"),
            optimal_makespan=data.get("optimal_makespan"), sum_of_costs=data.get("sum_of_costs"),
            initial_targets=data.get("initial_targets") or [-1] * k,
            arrivals=data.get("arrivals") or [None] * k, finished_on=data.get("finished_on") or [None] * k,
            paths=data.get("paths") or [],
            steps=tuple(StepRecord.from_row(s) for s in data.get("steps") or [] if "t" in s),
            calls=data.get("calls") or [], stats=data.get("stats") or {}, error=data.get("error"), wall_s=wall_s,
        )

    @classmethod
    def _build(cls, *, world: str, strategy: str, trial: int, seed: int | None, k: int, execution: str,
               ranking: str, makespan: Any, failed: Any, collisions: Any, static_makespan: Any,
               optimal_makespan: Any, sum_of_costs: Any, initial_targets: Sequence[Any],
               arrivals: Sequence[Any], finished_on: Sequence[Any], paths: Sequence[Sequence[Sequence[Any]]],
               steps: tuple[StepRecord, ...], calls: Sequence[ModelCall | Mapping[str, Any]],
               stats: Mapping[str, Any],
               error: Any, wall_s: float | None) -> EpisodeRecord:
        world, strategy = str(world), str(strategy)
        return cls(
            world=world, strategy=strategy, trial=int(trial), seed=_int(seed), agents=int(k),
            execution=str(execution), ranking=str(ranking), makespan=int(makespan), failed=bool(failed),
            collisions=int(collisions), static_makespan=_int(static_makespan),
            optimal_makespan=_int(optimal_makespan), sum_of_costs=_int(sum_of_costs),
            initial_targets=tuple(int(g) for g in initial_targets),
            arrivals=tuple(_int(a) for a in arrivals), finished_on=tuple(_int(g) for g in finished_on),
            paths=tuple(_cells(p) for p in paths),
            steps=steps,
            calls=tuple(_call_record(rec, world=world, strategy=strategy, trial=int(trial), seq=seq)
                        for seq, rec in enumerate(calls)),
            stats=_plain_dict(stats), error=None if error is None else str(error),
            wall_s=None if wall_s is None else float(wall_s),
        )

    def to_row(self) -> dict[str, Any]:
        """The flat row: scalar columns, then the policy's scalar counters (bench's ``episodes.csv``;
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
        out.update(self.stats)
        if self.error:
            out["error"] = self.error
        if paths:
            out["paths"] = {str(i + 1): [list(c) for c in p] for i, p in enumerate(self.paths)}
        if steps:
            out["steps"] = [s.to_row() for s in self.steps]
        return out


# ----------------------------------------------------------------------------- episode stats


@dataclass(frozen=True)
class DynamicStats:
    """A changing world's stats (:mod:`goalassign.execution.changes`): events applied, goals in all, goals
    served, service times (steps from a goal's appearance to its service; None when none was served) and goals
    served per 100 steps."""

    events: int
    goals_total: int
    goals_served: int
    service_mean: float | None
    service_max: int | None
    throughput_100: float

    def to_dict(self) -> dict[str, Any]:
        return {"events": self.events, "goals_total": self.goals_total, "goals_served": self.goals_served,
                "service_mean": self.service_mean, "service_max": self.service_max,
                "throughput_100": self.throughput_100}


@dataclass(frozen=True)
class MapfStats:
    """Execution ``mapf``'s stats: the search nodes its planner expanded."""

    expanded: int

    def to_dict(self) -> dict[str, Any]:
        return {"mapf_expanded": self.expanded}


@dataclass(frozen=True, eq=False)
class EpisodeStats(Mapping[str, Any]):
    """An episode's stats, in typed parts, each written by the layer that owns it.

    ``statuses``: how many rankings ended in each :data:`~goalassign.vocab.RankStatus` (execution);
    ``policy``: the policy's own counters (LLM calls, tokens and cost, messages, move calls, auction
    messages: :meth:`goalassign.policies.base.Policy.stats`); ``mapf`` and ``dynamic``: the execution model's
    and the changing world's, or None where they do not apply. As a mapping it is the flat, stored form
    (``status_<status>``, then the policy's counters, then ``mapf_expanded``, then the dynamic stats), which
    the CLI's JSON, bench's CSV and the store write.
    """

    statuses: Mapping[str, int] = field(default_factory=dict)
    policy: Mapping[str, Any] = field(default_factory=dict)
    mapf: MapfStats | None = None
    dynamic: DynamicStats | None = None
    _flat: dict[str, Any] = field(init=False, repr=False, compare=False, default_factory=dict)

    def __post_init__(self) -> None:
        flat: dict[str, Any] = {f"status_{k}": int(v) for k, v in self.statuses.items()}
        flat.update(self.policy)
        for part in (self.mapf, self.dynamic):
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
        return dict(self._flat)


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
