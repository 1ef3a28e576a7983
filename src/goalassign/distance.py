"""BFS distances on the 4-connected grid.

Distances are ``int32``; :data:`UNREACHABLE` (-1) marks a cell that cannot be
reached. No float ``inf`` ever appears in these arrays: code that needs an
ordering should use :func:`as_cost`, which maps the marker to a large finite
value.

The BFS kernel is compiled with numba (one queue-based BFS per source, O(N^2)
each), so a 256x256 grid with 1000 goals takes a fraction of a second.
"""

from __future__ import annotations

import functools
import os
from concurrent.futures import ThreadPoolExecutor

import numba
import numpy as np

from .errors import InputError
from .world import Scenario

#: Marker for "no path" in every distance array of this package.
UNREACHABLE: int = -1
#: Largest memory the int32 goal fields of one scenario may take (k * N * N * 4 bytes).
MAX_FIELD_BYTES: int = 8 * 2**30

#: Sources per thread below which distance fields are computed on one thread (threads cost ~0.1 ms).
_SOURCES_PER_THREAD = 32


@numba.njit(cache=True, nogil=True)
def _bfs_many(free: np.ndarray, sources: np.ndarray, out: np.ndarray) -> None:  # pragma: no cover
    n_rows, n_cols = free.shape
    n = n_rows * n_cols
    queue = np.empty(n, dtype=np.int64)
    dr = np.array([1, -1, 0, 0])
    dc = np.array([0, 0, -1, 1])
    for s in range(sources.shape[0]):
        field = out[s]
        field[:, :] = -1
        r0 = sources[s, 0]
        c0 = sources[s, 1]
        if not free[r0, c0]:
            continue
        field[r0, c0] = 0
        head = 0
        tail = 0
        queue[tail] = r0 * n_cols + c0
        tail += 1
        while head < tail:
            cell = queue[head]
            head += 1
            r = cell // n_cols
            c = cell - r * n_cols
            d = field[r, c] + 1
            for m in range(4):
                rr = r + dr[m]
                cc = c + dc[m]
                if 0 <= rr < n_rows and 0 <= cc < n_cols and free[rr, cc] and field[rr, cc] < 0:
                    field[rr, cc] = d
                    queue[tail] = rr * n_cols + cc
                    tail += 1


def distance_fields(obstacles: np.ndarray, sources: np.ndarray) -> np.ndarray:
    """BFS distance from each source cell to every cell.

    ``obstacles`` is a ``(N, N)`` bool mask, ``sources`` a ``(m, 2)`` array of
    ``(row, col)``. Returns ``(m, N, N)`` int32; obstacle cells, unreachable
    cells and fields of sources standing on an obstacle hold :data:`UNREACHABLE`.
    """
    free = np.ascontiguousarray(~np.asarray(obstacles, dtype=bool))
    src = np.ascontiguousarray(np.asarray(sources, dtype=np.int64).reshape(-1, 2))
    out = np.empty((src.shape[0], *free.shape), dtype=np.int32)
    m = src.shape[0]
    threads = min(os.cpu_count() or 1, m // _SOURCES_PER_THREAD)
    if threads > 1:
        # The kernel releases the GIL: split the sources into contiguous blocks, one per thread.
        bounds = np.linspace(0, m, threads + 1).astype(int)
        with ThreadPoolExecutor(threads) as pool:
            list(pool.map(lambda ab: _bfs_many(free, src[ab[0]:ab[1]], out[ab[0]:ab[1]]),
                          zip(bounds[:-1], bounds[1:], strict=True)))
    elif m:
        _bfs_many(free, src, out)
    return out


def distance_field(obstacles: np.ndarray, source: tuple[int, int]) -> np.ndarray:
    """BFS distance from one cell (see :func:`distance_fields`)."""
    return distance_fields(obstacles, np.asarray([source]))[0]


def agent_goal_matrix(fields: np.ndarray, agents: np.ndarray) -> np.ndarray:
    """``(k_agents, k_goals)`` distances, from goal fields ``(k_goals, N, N)``."""
    a = np.asarray(agents, dtype=np.int64).reshape(-1, 2)
    return np.ascontiguousarray(fields[:, a[:, 0], a[:, 1]].T)


class Distances:
    """Goal distance fields of a scenario and its agent-goal matrix.

    ``fields[g]`` is the BFS field from goal ``g``; ``matrix[i, g]`` the distance
    from agent ``i``'s start cell to goal ``g``.
    """

    def __init__(self, scenario: Scenario) -> None:
        need = scenario.k * scenario.size * scenario.size * 4
        if need > MAX_FIELD_BYTES:
            raise InputError(
                f"{scenario.k} goals on a {scenario.size}x{scenario.size} grid need "
                f"{need / 2**30:.1f} GiB of distance fields (limit {MAX_FIELD_BYTES / 2**30:.0f} GiB)"
            )
        self.scenario = scenario
        self.fields = distance_fields(scenario.obstacles, scenario.goals)
        self.matrix = agent_goal_matrix(self.fields, scenario.agents)

    def at(self, goal: int, cell: tuple[int, int] | np.ndarray) -> int:
        """Distance from ``cell`` to goal ``goal`` (:data:`UNREACHABLE` if none)."""
        return int(self.fields[goal, int(cell[0]), int(cell[1])])

    def row(self, cell: tuple[int, int] | np.ndarray) -> np.ndarray:
        """Distances from ``cell`` to every goal."""
        return self.fields[:, int(cell[0]), int(cell[1])]

    @functools.cached_property
    def optimal_makespan(self) -> int | None:
        """The bottleneck (Optimal) value of :attr:`matrix`, None if infeasible; computed once."""
        from .solvers import bottleneck_value

        return bottleneck_value(self.matrix)

    @property
    def feasible(self) -> bool:
        """Whether every agent can reach every goal (the generator's default requirement)."""
        return bool((self.matrix != UNREACHABLE).all())


def as_cost(matrix: np.ndarray, big: int | None = None) -> np.ndarray:
    """Copy of an int distance matrix with :data:`UNREACHABLE` replaced by ``big``.

    ``big`` defaults to a value larger than any possible sum of finite entries,
    so an assignment that uses it is recognisable as infeasible.
    """
    m = np.asarray(matrix, dtype=np.int64)
    if big is None:
        finite = m[m != UNREACHABLE]
        big = int((finite.max() if finite.size else 0) + 1) * max(1, m.shape[0]) + 1
    return np.where(m == UNREACHABLE, big, m)
