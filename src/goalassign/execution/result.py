"""What an episode produced: :class:`Outcome` (how an execution model ended it), and the episode's
:class:`~goalassign.records.EpisodeRecord` (:func:`episode_result`).

Agents and goals are 0-based indices here; :meth:`~goalassign.records.EpisodeRecord.to_json`
gives the public form.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

from ..records import DynamicStats, EpisodeRecord, EpisodeStats, MapfStats, NegotiationStats

if TYPE_CHECKING:
    from .episode import Episode
    from .options import EpisodeOptions

__all__ = ["EpisodeResult", "Outcome", "episode_result", "walked"]


#: The one episode type, from simulation to the store and back (:class:`goalassign.records.EpisodeRecord`);
#: ``EpisodeResult`` is its name where execution returns it.
EpisodeResult = EpisodeRecord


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
                   dynamic: DynamicStats | None = None) -> EpisodeRecord:
    """The :class:`~goalassign.records.EpisodeRecord` of a finished episode: its outcome, paths, steps, counters and calls.

    ``dynamic``: a changing world's stats (:meth:`goalassign.execution.loop.World.stats`)."""
    negotiation = NegotiationStats(ep.messages, ep.message_tokens) if ep.protocol == "negotiate" else None
    pol = ep.policy
    stats = EpisodeStats(statuses=dict(ep.statuses), usage=pol.usage(), navigation=pol.navigation(),
                         negotiation=negotiation, policy=pol.stats(), mapf=out.mapf, dynamic=dynamic)
    return EpisodeRecord(
        world=ep.sc.name,
        strategy=opts.strategy or ep.policy.name,
        execution=opts.execution,
        ranking=opts.ranking,
        agents=ep.sc.k,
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
        steps=ep.steps,
        stats=stats,
        calls=ep.policy.records(),
        error=out.error,
        trial=opts.trial,
        seed=opts.seed,
    )
