"""The step rules of ``docs/semantics.md`` as small functions of an :class:`~goalassign.execution.episode.Episode`.

:func:`step_reference` (move and collide, the paper's rules), :func:`step_strict`
(ours: conflict-free stepping), :func:`collide`, :func:`finish` and
:func:`drop_lost_targets`, plus :func:`bfs_path`. The step loop
(:mod:`goalassign.execution.loop`) runs them; the compiled kernel
(:mod:`goalassign.execution.kernel`) implements the same rules over arrays.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from ..distance import UNREACHABLE
from ..state import EpisodeState
from ..world import MOVES

if TYPE_CHECKING:
    from .episode import Episode

__all__ = ["bfs_path", "collide", "drop_lost_targets", "finish", "step_reference", "step_strict"]


def bfs_path(field_: np.ndarray, start: tuple[int, int], size: int) -> list[tuple[int, int]]:
    """Shortest path down a goal's distance field (ties up, down, left, right)."""
    path = [start]
    r, c = start
    d = int(field_[r, c])
    if d == UNREACHABLE:
        return path
    while d > 0:
        for dr, dc in MOVES:
            rr, cc = r + dr, c + dc
            if 0 <= rr < size and 0 <= cc < size and int(field_[rr, cc]) == d - 1:
                r, c, d = rr, cc, d - 1
                path.append((r, c))
                break
    return path


def finish(
    ep: Episode, agents: list[int], t: int, arrivals: list[int | None], finished_on: list[int | None],
    own_only: bool,
) -> list[int]:
    """An agent standing on an unclaimed goal (``own_only``: its own target) finishes and claims it.

    Returns the agents still active.
    """
    st = ep.state
    still = []
    for i in agents:
        g = ep.goal_at.get(ep.cells[i])
        if g is None or g not in st.remaining or (own_only and g != st.targets[i]):
            still.append(i)
            continue
        st.active[i] = False
        st.remaining.remove(g)
        arrivals[i] = t
        finished_on[i] = g
    return still


def drop_lost_targets(st: EpisodeState, agents: list[int]) -> None:
    """Rank once: an active agent whose target was claimed by another agent has no target any more."""
    remaining = set(st.remaining)
    for i in agents:
        if st.targets[i] >= 0 and int(st.targets[i]) not in remaining:
            st.targets[i] = -1


def collide(ep: Episode, agents: list[int], proposals: dict[int, tuple[tuple[int, int], int]]) -> int:
    """Step 4 of the reference rules: in index order, each agent of ``agents`` moves to its proposed
    ``(cell, move index)`` unless a lower-numbered agent proposed that cell this step (a collision: it
    stays, as does an agent with no proposal). Returns the collisions counted."""
    proposed: set[tuple[int, int]] = set()
    collisions = 0
    for i in agents:
        prop = proposals.get(i)
        if prop is not None and prop[0] in proposed:
            collisions += 1
            prop = None
        if prop is None:
            ep.stay(i)
        else:
            proposed.add(prop[0])
            ep.move(i, prop[0], prop[1])
    return collisions


def step_reference(ep: Episode, agents: list[int]) -> int:
    """Move and collide (steps 3 and 4 of the reference rules); returns the collisions counted."""
    targets = ep.state.targets.tolist()
    occupied = {ep.cells[i] for i in agents}  # cells occupied at the start of the step
    proposals: dict[int, tuple[tuple[int, int], int]] = {}
    for i in agents:
        g = targets[i]
        best: tuple[int, int] | None = None
        best_d = best_m = 0
        f = ep.field(g) if g >= 0 else None
        if ep.beliefs is not None:  # partial observability: the agent's own belief field (or exploration)
            f = ep.beliefs.field(i, g, ep.cells[i])
        if f is not None:
            # The free neighbour nearest the target, even if farther than the current cell;
            # strict < keeps the first in MOVES order (up, down, left, right) on ties. A neighbour
            # from which the target cannot be reached is never taken: with none left, the agent stands.
            for m, cell in ep.neighbours(ep.cells[i]):
                if cell in occupied:
                    continue
                d = f[cell[0]][cell[1]]
                if d == UNREACHABLE:
                    continue
                if best is None or d < best_d:
                    best, best_d, best_m = cell, d, m
        if best is not None:
            proposals[i] = (best, best_m)
    return collide(ep, agents, proposals)


def step_strict(ep: Episode, agents: list[int]) -> int:
    """Conflict-free stepping along shortest paths; returns how many moves were blocked."""
    st = ep.state
    targets = st.targets.tolist()
    cur = {i: ep.cells[i] for i in agents}
    want: dict[int, tuple[int, int]] = {}
    move_of: dict[int, int] = {}
    for i in agents:
        g = targets[i]
        want[i] = cur[i]
        f = ep.field(g) if g >= 0 else None
        if ep.beliefs is not None:  # partial observability: the agent's own belief field (or exploration)
            f = ep.beliefs.field(i, g, cur[i])
        if f is None:
            continue
        d0 = f[cur[i][0]][cur[i][1]]
        if d0 <= 0:
            continue
        for m, cell in ep.neighbours(cur[i]):
            if f[cell[0]][cell[1]] == d0 - 1:
                want[i] = cell
                move_of[i] = m
                break
    blocked = 0
    changed = True
    while changed:
        changed = False
        staying = {cur[i] for i in agents if want[i] == cur[i]}
        owner: dict[tuple[int, int], int] = {}
        for i in agents:  # index order: the lower-numbered agent keeps a contested cell
            if want[i] == cur[i]:
                continue
            cell = want[i]
            if cell in staying or cell in owner:
                want[i] = cur[i]
                blocked += 1
                changed = True
                continue
            owner[cell] = i
        by_cell = {cur[i]: i for i in agents}
        for i in agents:
            j = by_cell.get(want[i])
            if j is not None and j != i and want[j] == cur[i] and i > j:
                want[i] = cur[i]  # swap: the higher-numbered agent waits
                blocked += 1
                changed = True
    for i in agents:
        if want[i] != cur[i]:
            ep.move(i, want[i], move_of[i])
        else:
            ep.stay(i)
    return blocked
