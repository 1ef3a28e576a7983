"""Execution ``pibt``: every agent on the board takes one PIBT step per step (:mod:`goalassign.pibt`).

Priority Inheritance with Backtracking (Okumura et al.) moves all agents at once
with no vertex and no swap conflict. Agents head for their targets along the goal
fields; an agent with no target prefers to stay but may be pushed. Priorities are
the steps since the agent last got a target, ties by agent number (agent 1 first):
in a world that does not change every agent got its target at t = 0, so agent 1
decides first, as in the paper's collision rule. An agent finishes only on its own
target (as under ``strict``) and then leaves the board. Re-ranking every step
changes the targets the next step heads for. Ties between equally near cells keep
the order up, down, left, right (no noise: the episode is deterministic). An agent
that cannot reach its target within ``max_steps`` fails the episode.

Worlds that change during the episode (events, task streams) are refused before the
episode starts: a blocked cell would change the grid under the neighbour table. The
task-pool setting with PIBT is :mod:`goalassign.lifelong`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from ...pibt import Pibt, elapsed_priorities, neighbour_table
from ...world import MOVES
from ..loop import run_loop
from .base import ExecutionModel, Start

if TYPE_CHECKING:
    from ..episode import Episode
    from ..loop import StepRule, World
    from ..options import EpisodeOptions
    from ..result import Outcome

__all__ = ["MODEL", "pibt_rule"]

_MOVE_OF = {d: m for m, d in enumerate(MOVES)}


def pibt_rule(ep: Episode) -> StepRule:
    """The PIBT step rule of ``ep``'s grid: moves the active agents one step; counts no collisions (there are
    none)."""
    size = ep.sc.size
    pibt = Pibt(neighbour_table(ep.sc.obstacles))
    fields = np.asarray(ep.grid.arrays).reshape(len(ep.grid.arrays), -1)  # (goals, cells), a view
    since = np.zeros(ep.sc.k, dtype=np.int64)
    last = ep.state.targets.copy()

    def step(ep: Episode, agents: list[int]) -> int:
        if not agents:
            return 0
        idx = np.asarray(agents, dtype=np.int64)
        targets = ep.state.targets
        since[targets != last] = 0  # a new target restarts an agent's clock
        last[:] = targets
        cells = ep.state.positions[idx]
        pos = cells[:, 0] * size + cells[:, 1]
        nxt = pibt.step(pos, fields, targets[idx], elapsed_priorities(since[idx]))
        since[idx] += 1
        for i, a, b in zip(agents, pos.tolist(), nxt.tolist(), strict=True):
            if a == b:
                ep.stay(i)
                continue
            r, c = divmod(b, size)
            ep.move(i, (r, c), _MOVE_OF[(r - a // size, c - a % size)])
        return 0

    return step


def run(ep: Episode, opts: EpisodeOptions, world: World, start: Start) -> Outcome:
    """The step loop with the PIBT step rule."""
    return run_loop(ep, opts, pibt_rule(ep), world, start.agents)


MODEL = ExecutionModel("pibt", run, own_target_only=True)
