"""Execution ``static``: every agent walks its BFS shortest path to its t = 0 target; not simulated.

The makespan is the largest BFS distance of the assignment (how the paper scored Optimal and Random).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ...distance import UNREACHABLE
from ..result import Outcome
from ..rules import bfs_path
from .base import ExecutionModel, Start

if TYPE_CHECKING:
    from ..episode import Episode
    from ..loop import World
    from ..options import EpisodeOptions

__all__ = ["MODEL"]


def run(ep: Episode, opts: EpisodeOptions, world: World, start: Start) -> Outcome:
    """The static outcome of ``start``'s assignment (paths: BFS shortest paths)."""
    dist, k = ep.dist, ep.sc.k
    arrivals: list[int | None] = [None] * k
    finished_on: list[int | None] = [None] * k
    for i, g in enumerate(start.initial):
        if g >= 0 and dist.matrix[i, g] != UNREACHABLE:
            arrivals[i] = int(dist.matrix[i, g])
            finished_on[i] = g
            ep.paths[i] = bfs_path(dist.fields[g], ep.paths[i][0], ep.sc.size)
    failed = start.static_makespan is None
    return Outcome(opts.max_steps if failed else int(start.static_makespan or 0), failed, arrivals, finished_on, 0,
                   start.static_sum)


MODEL = ExecutionModel("static", run)
