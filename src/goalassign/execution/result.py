"""What an episode produced: :class:`Outcome` (how an execution model ended it) and :class:`EpisodeResult`.

Agents and goals are 0-based indices here; :meth:`EpisodeResult.to_json` gives the public
form and :class:`goalassign.records.EpisodeRecord` the stored one.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any

from ..records import DynamicStats, EpisodeRecord, EpisodeStats, MapfStats, StepRecord

if TYPE_CHECKING:
    from ..llm.callrecord import ModelCall
    from .episode import Episode
    from .options import EpisodeOptions

__all__ = ["EpisodeResult", "Outcome", "episode_result", "walked"]


@dataclass
class EpisodeResult:
    """Everything one run of one strategy on one world produced.

    Agents and goals are 0-based indices here; :meth:`to_json` gives the
    public form (agent numbers from "1", goal letters), and
    :class:`goalassign.records.EpisodeRecord` the stored one.
    """

    world: str
    strategy: str
    execution: str
    ranking: str
    k: int
    makespan: int
    failed: bool
    collisions: int
    arrivals: list[int | None]
    finished_on: list[int | None]
    initial_targets: list[int]
    static_makespan: int | None
    optimal_makespan: int | None
    paths: list[list[tuple[int, int]]]
    sum_of_costs: int | None = None
    #: One record per ranking step (with ``record_steps``), 0-based; :attr:`steps` labels them.
    step_records: list[StepRecord] = field(default_factory=list)
    #: Typed stats; as a mapping, their flat stored form (:class:`goalassign.records.EpisodeStats`).
    stats: EpisodeStats = field(default_factory=EpisodeStats)
    #: Per-call records of LLM policies (``Policy.records()``: typed, one per model call; ``to_record()`` is
    #: the stored JSON), empty for classical policies.
    calls: list[ModelCall] = field(default_factory=list)
    error: str | None = None

    @property
    def steps(self) -> list[dict[str, Any]]:
        """The step records in their labelled form (:meth:`goalassign.records.StepRecord.to_row`)."""
        return [s.to_row() for s in self.step_records]

    def to_json(self, *, paths: bool = False, steps: bool = False) -> dict[str, Any]:
        """The public JSON (:meth:`goalassign.records.EpisodeRecord.to_json`)."""
        return EpisodeRecord.from_result(self).to_json(paths=paths, steps=steps)

    def to_dict(self) -> dict[str, Any]:
        """Every field as plain data; steps in their labelled form, calls in their stored form
        (:meth:`goalassign.llm.callrecord.ModelCall.to_record`)."""
        out = asdict(self)
        out["step_records"] = self.steps
        out["calls"] = [c.to_record() for c in self.calls]
        out["stats"] = self.stats.to_dict()
        return {("steps" if k == "step_records" else k): v for k, v in out.items()}


@dataclass
class Outcome:
    """How an execution model ended an episode (0-based agents and goals, as in :class:`EpisodeResult`)."""

    makespan: int
    failed: bool
    arrivals: list[int | None]
    finished_on: list[int | None]
    collisions: int = 0
    sum_of_costs: int | None = None
    error: str | None = None
    #: Execution ``mapf``'s own stats.
    mapf: MapfStats | None = None


def walked(t: int, failed: bool, max_steps: int, arrivals: list[int | None], finished_on: list[int | None],
            collisions: int) -> Outcome:
    """The outcome of a step simulation that stopped at step ``t``: a failure counts ``max_steps``."""
    soc = None if failed else int(sum(a for a in arrivals if a is not None))
    return Outcome(max_steps if failed else t, failed, arrivals, finished_on, collisions, soc)


def episode_result(ep: Episode, out: Outcome, opts: EpisodeOptions, *, initial: list[int],
                   static_makespan: int | None, optimal_makespan: int | None,
                   dynamic: DynamicStats | None = None) -> EpisodeResult:
    """The :class:`EpisodeResult` of a finished episode: its outcome, paths, steps, counters and calls.

    ``dynamic``: a changing world's stats (:meth:`goalassign.execution.loop.World.stats`)."""
    stats = EpisodeStats(statuses=dict(ep.statuses), policy=ep.policy.stats(), mapf=out.mapf, dynamic=dynamic)
    return EpisodeResult(
        world=ep.sc.name,
        strategy=opts.strategy or ep.policy.name,
        execution=opts.execution,
        ranking=opts.ranking,
        k=ep.sc.k,
        makespan=int(out.makespan),
        failed=bool(out.failed),
        collisions=int(out.collisions),
        arrivals=out.arrivals,
        finished_on=out.finished_on,
        initial_targets=initial,
        static_makespan=static_makespan,
        optimal_makespan=optimal_makespan,
        paths=ep.paths,
        sum_of_costs=out.sum_of_costs,
        step_records=ep.steps,
        stats=stats,
        calls=ep.policy.records(),
        error=out.error,
    )
