"""Execution ``reference``: the paper's step simulation, rule for rule (``docs/semantics.md``).

Rank, resolve by index priority; every agent with a target moves to the free neighbour (not occupied at the
start of the step) nearest its target (ties up, down, left, right), even if that is farther; on a same-cell
proposal the higher-numbered agent stays (one collision per losing agent); an agent standing on *any*
unclaimed goal finishes and claims it. ``max_steps`` without everyone finished is a failure.

Three ways to run the same rules: the compiled kernel (:mod:`goalassign.execution.kernel`) for the classical
policies in a fixed world, the agents' own models choosing each move (``navigation: llm``,
:mod:`goalassign.execution.navigation`), and otherwise the Python step loop with :func:`~goalassign.execution.rules.step_reference`.
This is the only model that runs worlds that change during the episode.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from .. import kernel
from ..loop import StepRule, run_loop
from ..result import Outcome, walked
from ..rules import step_reference
from .base import ExecutionModel, Start

if TYPE_CHECKING:
    from ..episode import Episode
    from ..loop import World
    from ..options import EpisodeOptions

__all__ = ["MODEL", "compiled"]


def compiled(ep: Episode, opts: EpisodeOptions, world: World) -> bool:
    """Whether the compiled kernel runs this episode (same results as the step loop)."""
    return (not world.changes_world and ep.beliefs is None and opts.navigation == "bfs"
            and kernel.covers(ep.policy, opts.execution, opts.ranking, opts.protocol, opts.record_steps))


def _run_compiled(ep: Episode, opts: EpisodeOptions) -> Outcome:
    sim = kernel.run_reference(ep, ep.policy, ranking=opts.ranking, max_steps=opts.max_steps,
                               lost_target=opts.lost_target)
    ep.paths = sim.paths
    ep.statuses["ok"] += sim.ranked
    return walked(sim.t, sim.failed, opts.max_steps, sim.arrivals, sim.finished_on, sim.collisions)


def _step_rule(opts: EpisodeOptions) -> StepRule:
    if opts.navigation == "llm":  # the agents' models pick the moves, under the same rules
        from ..navigation import step_llm

        return step_llm
    return step_reference


def run(ep: Episode, opts: EpisodeOptions, world: World, start: Start) -> Outcome:
    """The reference rules: compiled where :func:`compiled` says so, else the step loop."""
    if compiled(ep, opts, world):
        return _run_compiled(ep, opts)
    return run_loop(ep, opts, _step_rule(opts), world, start.agents)


MODEL = ExecutionModel("reference", run, changing_worlds=True)
