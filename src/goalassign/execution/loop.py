"""The one step loop of every simulated episode, and the world it runs in.

Each step: re-rank when the ranking or the world asks for it, move by a step rule
(:mod:`goalassign.execution.rules`, or the agents' models under ``navigation: llm``),
finish, drop lost targets (rank once, ``lost_target: stand``), then let the world
change. The world is a :class:`World`: :class:`FixedWorld` for a world that does not
change, :class:`goalassign.execution.changes.ChangingWorld` for events and task
streams. A new source of changes (a task pool, say) is one more :class:`World`, not a
second loop.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Protocol

import numpy as np

from .result import Outcome, walked
from .rules import drop_lost_targets, finish

if TYPE_CHECKING:
    from ..records import DynamicStats
    from .episode import Episode
    from .options import EpisodeOptions

__all__ = ["FixedWorld", "StepRule", "World", "resolve", "run_loop"]

#: A step rule: moves the active ``agents`` of an episode one step; returns the collisions (or blocks) counted.
StepRule = Callable[["Episode", list[int]], int]


class World(Protocol):
    """The world an episode runs in, as the step loop sees it.

    ``changes_world`` says whether it can change during the episode (the compiled kernel and the
    unsimulated execution models run only worlds that cannot).
    """

    changes_world: bool

    def start(self, ep: Episode) -> list[int]:
        """The changes of step 0, before anyone ranks; returns the agents on the board."""

    def over(self, agents: list[int]) -> bool:
        """Whether the episode is over with ``agents`` on the board."""

    def complete(self) -> bool:
        """Whether every task is done already after a finish (the world then changes no more)."""

    def finish(self, ep: Episode, agents: list[int], t: int) -> tuple[list[int], bool]:
        """The finish rule after step ``t``: returns the agents still on the board, and whether one of them
        became free again (it must rank)."""

    def change(self, ep: Episode, t: int) -> list[int] | None:
        """The changes of step ``t`` (> 0); returns the agents on the board if anything changed, else None."""

    def outcome(self, t: int, agents: list[int], collisions: int, max_steps: int) -> Outcome:
        """How the episode ended at step ``t`` with ``agents`` left."""

    def stats(self, makespan: int) -> DynamicStats | None:
        """The world's own stats (a changing world's events and service times), or None."""


class FixedWorld:
    """A world that does not change: an agent standing on an unclaimed goal (``own_only``: its own target)
    finishes and leaves the board; the episode is over when every agent has finished."""

    changes_world = False

    def __init__(self, k: int, *, own_only: bool = False) -> None:
        self.own_only = own_only
        self.arrivals: list[int | None] = [None] * k
        self.finished_on: list[int | None] = [None] * k

    def start(self, ep: Episode) -> list[int]:
        return ep.state.active_agents

    def over(self, agents: list[int]) -> bool:
        return not agents

    def complete(self) -> bool:
        return False  # over() says it: no agent left

    def finish(self, ep: Episode, agents: list[int], t: int) -> tuple[list[int], bool]:
        return finish(ep, agents, t, self.arrivals, self.finished_on, self.own_only), False

    def change(self, ep: Episode, t: int) -> list[int] | None:
        return None

    def outcome(self, t: int, agents: list[int], collisions: int, max_steps: int) -> Outcome:
        return walked(t, bool(agents), max_steps, self.arrivals, self.finished_on, collisions)

    def stats(self, makespan: int) -> DynamicStats | None:
        return None


def resolve(ep: Episode, agents: list[int]) -> np.ndarray:
    """The targets of one ranking step (protocol included); with no goal to rank, every agent stands."""
    if not ep.state.remaining:
        return np.full(ep.sc.k, -1, dtype=np.int64)
    return ep.rank_and_resolve(agents)


def run_loop(ep: Episode, opts: EpisodeOptions, step: StepRule, world: World, agents: list[int]) -> Outcome:
    """Step the episode from t = 0 (targets already resolved) until ``world`` says it is over or
    ``opts.max_steps`` steps have passed."""
    st = ep.state
    every_step = opts.ranking == "every-step"
    stand = opts.ranking == "once" and opts.lost_target == "stand"
    collisions = t = 0
    rank = False
    while not world.over(agents) and t < opts.max_steps:
        if rank or (every_step and t > 0):
            st.targets = resolve(ep, agents)
        collisions += step(ep, agents)
        t += 1
        st.t = t
        agents, rank = world.finish(ep, agents, t)
        if stand:
            drop_lost_targets(st, agents)
        if world.complete() or t >= opts.max_steps:
            break
        changed = world.change(ep, t)
        if changed is not None:
            agents, rank = changed, True
    return world.outcome(t, agents, collisions, opts.max_steps)
