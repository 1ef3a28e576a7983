"""Partial observability: each agent's belief map, its own distances, and what it sees.

With ``view_radius: R`` an agent sees the cells within Chebyshev distance R of
its cell: their obstacles, the other agents on them and the goals on them.
Outside what it has seen it assumes free cells and no agents. A goal is known
once it has been seen, or from the start with ``goals_known``. Its distances
are BFS steps on its own belief map (the obstacles it has seen so far), updated
as it moves: every time it is asked to rank and every time it moves.

:class:`Beliefs` holds this for every agent of one episode and gives:

* :meth:`Beliefs.state_for`: the agent's own copy of the episode state, which
  is what a policy ranks from (greedy, LLM): the world with only the obstacles
  it has seen, the free goals it knows (``remaining``), the other agents in
  sight (``active``), and belief distance fields (goals it does not know are
  unreachable there, so no table shows them). The LLM prompt is rendered from
  it, so it shows only what the agent sees;
* :meth:`Beliefs.field`: the belief distance field an agent walks down toward
  its target. An agent without a target (it knows no free goal, or every goal
  it knows was taken this step) walks toward the nearest cell it has not seen
  yet; once it has seen every cell it can reach, it stands.

The moves themselves obey the reference rules (real obstacles, cells occupied
at the start of the step blocked, collisions by index, finishing on any free
goal). With R >= N - 1 an agent sees the whole grid from anywhere: every belief
equals the truth and every result equals full information's.

In a dynamic world (:mod:`goalassign.execution.changes`; ``dynamic=True``) :meth:`Beliefs.world_changed`
hands over the world as the events left it. An agent then looks at every cell
in view each time it looks, not only at new ones: it learns a block, an unblock
or a new goal when the cell is in view (with ``goals_known``, a new goal is
known as soon as it appears). What it saw earlier and cannot see now stays as
it saw it.
"""

from __future__ import annotations

import functools
from dataclasses import replace
from typing import Any

import numpy as np

from ..distance import UNREACHABLE, Distances, distance_fields, field_dtype, padded_grid
from ..state import EpisodeState
from ..world import Scenario

__all__ = ["Beliefs"]


class Beliefs:
    """Belief maps of every agent of one episode (see the module docstring)."""

    def __init__(self, scenario: Scenario, radius: int, goals_known: bool = False, *,
                 dynamic: bool = False) -> None:
        """``dynamic``: the world changes during the episode (:meth:`world_changed`), so every look
        re-reads every cell in view."""
        if radius < 1:
            raise ValueError("view_radius must be >= 1")
        n, k = scenario.size, scenario.k
        self.sc = scenario
        self.radius = int(radius)
        self.goals_known = bool(goals_known)
        self.seen = np.zeros((k, n, n), dtype=bool)
        self.walls = np.zeros((k, n, n), dtype=bool)
        self.known: list[set[int]] = [set(range(k)) if goals_known else set() for _ in range(k)]
        self._at: list[tuple[int, int] | None] = [None] * k
        self._fields: list[np.ndarray | None] = [None] * k  # raw belief fields, every goal
        self._lists: list[dict[int, list[list[int]]]] = [{} for _ in range(k)]
        self._explore: list[list[list[int]] | None | bool] = [False] * k  # False: not computed
        self._views: list[tuple[frozenset[int], Scenario, Distances] | None] = [None] * k
        self._goal_cells = [(int(r), int(c)) for r, c in scenario.goals.tolist()]
        #: The world may change (or did: :meth:`world_changed`), so every look compares the view with the truth.
        self.dynamic = bool(dynamic)

    def world_changed(self, scenario: Scenario) -> None:
        """The world as a dynamic episode's events left it (same agents; goals only added, in id order)."""
        added = range(len(self._goal_cells), len(scenario.goals))
        self.sc = scenario
        self._goal_cells = [(int(r), int(c)) for r, c in scenario.goals.tolist()]
        self.dynamic = True
        if self.goals_known:
            for known in self.known:
                known.update(added)
        k = len(self._at)
        self._at = [None] * k  # everyone looks again, from where it stands
        self._views = [None] * k
        if len(added):  # a belief map changes only when its agent looks; new goals add fields to it
            cells = scenario.goals[added.start:]
            for i, f in enumerate(self._fields):
                if f is not None:
                    self._fields[i] = np.concatenate([f, distance_fields(self.walls[i], cells, f.dtype)])

    # ------------------------------------------------------------------ observing

    def window(self, cell: tuple[int, int]) -> tuple[slice, slice]:
        r, c = cell
        n, d = self.sc.size, self.radius
        return slice(max(0, r - d), min(n, r + d + 1)), slice(max(0, c - d), min(n, c + d + 1))

    def sees(self, i: int, cell: tuple[int, int], other: tuple[int, int]) -> bool:
        """Whether an agent at ``cell`` sees ``other`` (Chebyshev distance <= R)."""
        return max(abs(cell[0] - other[0]), abs(cell[1] - other[1])) <= self.radius

    def observe(self, i: int, cell: tuple[int, int]) -> None:
        """Agent ``i`` looks around from ``cell``: cells seen, obstacles and goals on them learnt."""
        if self._at[i] == cell:
            return
        self._at[i] = cell
        rows, cols = self.window(cell)
        new = ~self.seen[i, rows, cols]
        if self.dynamic:  # a seen cell may have changed, and a goal may have appeared on it
            self.seen[i, rows, cols] = True
            truth = self.sc.obstacles[rows, cols]
            changed = bool((self.walls[i, rows, cols] != truth).any())
            if changed:
                self.walls[i, rows, cols] = truth
            if changed or new.any():
                self._explore[i] = False
            if changed:
                self._fields[i] = None
                self._lists[i] = {}
                self._views[i] = None
        else:
            if not new.any():
                return
            self.seen[i, rows, cols] = True
            self._explore[i] = False
            if (self.sc.obstacles[rows, cols] & new).any():
                self.walls[i, rows, cols] = self.sc.obstacles[rows, cols]
                self._fields[i] = None
                self._lists[i] = {}
                self._views[i] = None
        if not self.goals_known:
            for g, (r, c) in enumerate(self._goal_cells):
                if g not in self.known[i] and rows.start <= r < rows.stop and cols.start <= c < cols.stop:
                    self.known[i].add(g)

    # ------------------------------------------------------------------ distances

    def fields(self, i: int) -> np.ndarray:
        """Agent ``i``'s BFS fields of every goal on its belief map."""
        f = self._fields[i]
        if f is None:  # (a dynamic world's belief map may hold walls the world no longer has)
            dtype = field_dtype(self.walls[i] if self.dynamic else self.sc.obstacles)
            f = self._fields[i] = distance_fields(self.walls[i], self.sc.goals, dtype)
        return f

    def field(self, i: int, goal: int, cell: tuple[int, int]) -> list[list[int]] | None:
        """The field agent ``i`` at ``cell`` walks down: its target's (``goal`` >= 0), else exploration's.

        None: nothing to walk toward (no target and nothing unseen within reach).
        """
        self.observe(i, cell)
        if goal >= 0:
            lists = self._lists[i]
            out = lists.get(goal)
            if out is None:
                out = lists[goal] = self.fields(i)[goal].tolist()
            return out
        return self._exploration(i)

    def _exploration(self, i: int) -> list[list[int]] | None:
        """Distance to the nearest unseen cell on agent ``i``'s belief map (None if none is reachable).

        One multi-source BFS from every unseen cell (compiled, :func:`_nearest_unseen`); unseen cells are
        never walls on a belief map, so every one is a source.
        """
        cached = self._explore[i]
        if cached is not False:
            return cached  # type: ignore[return-value]
        unseen = np.argwhere(~self.seen[i])
        out: list[list[int]] | None = None
        at = self._at[i]
        if unseen.size and at is not None:
            n = self.sc.size
            template = padded_grid(self.walls[i])
            sources = np.ascontiguousarray((unseen[:, 0] + 1) * (n + 2) + unseen[:, 1] + 1)
            dist = np.empty((n, n), dtype=np.int32)
            _kernel()(template, n, sources, dist)
            if dist[at] != UNREACHABLE:
                out = dist.tolist()
        self._explore[i] = out
        return out

    # ------------------------------------------------------------------ what a policy ranks from

    def state_for(self, i: int, state: EpisodeState) -> EpisodeState:
        """Agent ``i``'s own view of ``state`` (see the module docstring)."""
        me = (int(state.positions[i][0]), int(state.positions[i][1]))
        self.observe(i, me)
        known = frozenset(self.known[i])
        hit = self._views[i]
        if hit is None or hit[0] != known:
            sc = replace(self.sc, obstacles=self.walls[i].copy())
            d = Distances.__new__(Distances)
            d.scenario = sc
            fields = self.fields(i).copy()
            unknown = [g for g in range(len(self.sc.goals)) if g not in known]
            if unknown:
                fields[unknown] = UNREACHABLE
            d.fields = fields
            d.matrix = np.ascontiguousarray(fields[:, sc.agents[:, 0], sc.agents[:, 1]].T).astype(np.int32)
            hit = self._views[i] = (known, sc, d)
        _, sc, d = hit
        active = state.active.copy()
        for j in np.flatnonzero(active).tolist():
            if j != i and not self.sees(i, me, (int(state.positions[j][0]), int(state.positions[j][1]))):
                active[j] = False
        return replace(state, scenario=sc, distances=d, active=active,
                       remaining=[g for g in state.remaining if g in known])


def _nearest_unseen(template: np.ndarray, n_cols: int, sources: np.ndarray,
                    out: np.ndarray) -> None:  # pragma: no cover - compiled
    """``out[r, c]``: BFS distance from ``(r, c)`` to the nearest padded cell of ``sources``, -1 where none.

    ``template`` is :func:`goalassign.distance.padded_grid` of the belief walls (-1 on walls and the border,
    -2 on free cells); the BFS starts from every source at once.
    """
    width = n_cols + 2
    dist = template.copy()
    queue = np.empty(template.shape[0], dtype=np.int32)
    tail = 0
    for p in sources:
        dist[p] = 0
        queue[tail] = p
        tail += 1
    head = 0
    while head < tail:
        p = queue[head]
        head += 1
        d = dist[p] + 1
        for q in (p + width, p - width, p - 1, p + 1):
            if dist[q] == -2:
                dist[q] = d
                queue[tail] = q
                tail += 1
    for r in range(out.shape[0]):
        base = (r + 1) * width + 1
        for c in range(n_cols):
            v = dist[base + c]
            out[r, c] = v if v >= 0 else -1


@functools.cache
def _kernel() -> Any:
    """:func:`_nearest_unseen` compiled by numba (or loaded from its on-disk cache), on first use."""
    import numba

    return numba.njit(cache=True, nogil=True)(_nearest_unseen)
