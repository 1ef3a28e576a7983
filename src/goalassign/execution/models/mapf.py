"""Execution ``mapf``: conflict-free paths for the t = 0 targets from a MAPF solver (:mod:`goalassign.mapf`),
checked by our own plan checker."""

from __future__ import annotations

from typing import TYPE_CHECKING

from ...records import MapfStats
from ..result import Outcome
from .base import ExecutionModel, Start

if TYPE_CHECKING:
    from ..episode import Episode
    from ..loop import World
    from ..options import EpisodeOptions

__all__ = ["MODEL"]


def run(ep: Episode, opts: EpisodeOptions, world: World, start: Start) -> Outcome:
    """Plan, check and score the paths of ``start``'s assignment (``mapf_expanded``: the planner's work)."""
    from ...mapf import plan_paths

    plan = plan_paths(ep.sc, start.initial, ep.dist, solver=opts.mapf_solver, max_steps=opts.max_steps)
    ep.paths = plan.paths
    arrivals = list(plan.arrivals)
    finished_on = [g if a is not None else None for g, a in zip(start.initial, arrivals, strict=True)]
    # A planner's error goes in the result's error, not in its steps.
    return Outcome(opts.max_steps if plan.failed else plan.makespan, plan.failed, arrivals, finished_on, 0,
                   plan.sum_of_costs, plan.error, mapf=MapfStats(int(plan.expanded)))


MODEL = ExecutionModel("mapf", run)
