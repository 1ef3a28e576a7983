"""What an execution model is: :class:`ExecutionModel` (a name, a run function, its rules) and :class:`Start`.

An execution model turns the targets resolved at t = 0 into an :class:`~goalassign.execution.result.Outcome`.
Each lives in one module of this package and is registered in :data:`goalassign.execution.models.REGISTRY`
under its :data:`~goalassign.vocab.Execution` name.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

from ...vocab import Execution

if TYPE_CHECKING:
    from ..episode import Episode
    from ..loop import World
    from ..options import EpisodeOptions
    from ..result import Outcome

__all__ = ["ExecutionModel", "Start"]


@dataclass(frozen=True)
class Start:
    """An episode at t = 0: the agents on the board, their resolved targets (-1: none) and the static cost of
    that assignment (None when some agent has no reachable target, or the world changes)."""

    agents: list[int]
    initial: list[int]
    static_makespan: int | None
    static_sum: int | None


@dataclass(frozen=True)
class ExecutionModel:
    """One execution model.

    ``run(episode, options, world, start)`` runs it. ``own_target_only``: the finish rule counts an agent
    only on its own target (strict). ``changing_worlds``: it runs worlds that change during the episode
    (events, task streams); the others refuse them before the episode starts.
    """

    name: Execution
    run: Callable[[Episode, EpisodeOptions, World, Start], Outcome]
    own_target_only: bool = False
    changing_worlds: bool = False
