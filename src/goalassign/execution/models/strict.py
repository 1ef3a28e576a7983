"""Execution ``strict`` (ours): agents finish only on their own target, step only to a neighbour strictly
nearer it or wait; vertex and swap conflicts are forbidden (the higher-numbered agent waits), following into a
cell vacated in the same step is allowed. Deadlock runs into ``max_steps`` and fails."""

from __future__ import annotations

from typing import TYPE_CHECKING

from ..loop import run_loop
from ..rules import step_strict
from .base import ExecutionModel, Start

if TYPE_CHECKING:
    from ..episode import Episode
    from ..loop import World
    from ..options import EpisodeOptions
    from ..result import Outcome

__all__ = ["MODEL"]


def run(ep: Episode, opts: EpisodeOptions, world: World, start: Start) -> Outcome:
    """The step loop with the strict step rule."""
    return run_loop(ep, opts, step_strict, world, start.agents)


MODEL = ExecutionModel("strict", run, own_target_only=True)
