"""BFS distances on the 4-connected grid.

:data:`UNREACHABLE` (-1) marks a cell that cannot be reached (it is defined by
:mod:`goalassign.solvers`, which reads the matrices, and imported from here). No
float ``inf`` ever appears in these arrays: code that needs an ordering should
use :func:`as_cost`, which maps the marker to a large finite value.

:func:`distance_fields` returns ``int32`` fields; :class:`Distances` stores its
goal fields in the smallest signed integer type that holds the grid's largest
possible distance (:func:`field_dtype`: ``int8``, ``int16`` or ``int32``), with
the same values, and keeps its agent-goal :attr:`~Distances.matrix` ``int32``.

The BFS kernel is compiled with numba: one level-synchronous BFS per source on
a grid padded with a blocked border (no bounds checks in the inner loop), the
sources split over all cores (threads; the kernel releases the GIL), so a
256x256 grid with 1000 goals takes a fraction of a second.
"""

from __future__ import annotations

import functools
import os
import sys
from concurrent.futures import ThreadPoolExecutor
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from .errors import InputError
from .solvers import UNREACHABLE, bottleneck_value

if TYPE_CHECKING:
    from .world import Scenario

#: Largest memory the goal fields of one scenario may take (k * N * N * the field dtype's size).
MAX_FIELD_BYTES: int = 8 * 2**30



def field_memory_limit() -> int:
    """Bytes the distance fields of one scenario may take: :data:`MAX_FIELD_BYTES`, or half of the
    machine's physical memory if that is less (so a world too big for the machine is one line, not a
    MemoryError)."""
    try:
        physical = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (AttributeError, ValueError, OSError):
        return MAX_FIELD_BYTES
    return int(min(MAX_FIELD_BYTES, physical // 2))


#: Sources per thread below which distance fields are computed on one thread (threads cost ~0.1 ms).
_SOURCES_PER_THREAD = 32
#: Value of a free, not yet reached cell in the padded BFS scratch (obstacles and the border hold -1).
_UNSEEN = -2
#: Largest BFS work (sources x cells) that :func:`goal_rows` and :func:`bottleneck_lower_bound` do
#: with numpy while numba is not loaded yet: loading numba's cached kernels costs far more.
TINY_WORK = 1 << 16
#: Largest grid (cells) of that numpy path: one numpy pass per BFS level, and a maze of n cells
#: can have n levels.
TINY_CELLS = 1024


def _tiny(work: int, cells: int) -> bool:
    """Whether BFS of ``work`` source-cells on a grid of ``cells`` runs in numpy (:func:`_fields_numpy`)."""
    return work <= TINY_WORK and cells <= TINY_CELLS and "numba" not in sys.modules


def _fields_numpy(blocked: np.ndarray, sources: np.ndarray) -> np.ndarray:
    """:func:`distance_fields` (``int32``) by level-synchronous BFS on boolean masks, every source at once.

    One numpy dilation per BFS level, so small worlds need no compiled kernel.
    BFS distances are unique, so these are the same fields.
    """
    n_rows, n_cols = blocked.shape
    src = np.asarray(sources, dtype=np.int64).reshape(-1, 2)
    m = src.shape[0]
    out = np.full((m, n_rows, n_cols), UNREACHABLE, dtype=np.int32)
    ok = np.flatnonzero(~blocked[src[:, 0], src[:, 1]])  # a source on an obstacle reaches nothing
    seen = np.broadcast_to(blocked, out.shape).copy()
    front = np.zeros(out.shape, dtype=bool)
    front[ok, src[ok, 0], src[ok, 1]] = True
    seen |= front
    out[front] = 0
    d = 0
    while front.any():
        d += 1
        nxt = np.zeros_like(front)
        nxt[:, 1:, :] |= front[:, :-1, :]
        nxt[:, :-1, :] |= front[:, 1:, :]
        nxt[:, :, 1:] |= front[:, :, :-1]
        nxt[:, :, :-1] |= front[:, :, 1:]
        nxt &= ~seen
        seen |= nxt
        out[nxt] = d
        front = nxt
    return out


def _bfs_block(template: np.ndarray, n_cols: int, sources: np.ndarray, out: np.ndarray) -> None:  # pragma: no cover
    """BFS from each padded source cell; ``out[s]`` gets the interior, unreached cells as -1.

    ``template`` is the flattened ``(rows + 2) x (n_cols + 2)`` grid: -1 on obstacles and the
    border, :data:`_UNSEEN` on free cells; ``sources`` are padded flat cell indices. Compiled by
    :func:`_kernels` (plain Python here, so that importing this module does not import numba).
    """
    width = n_cols + 2
    n_rows = out.shape[1]
    dist = np.empty(template.shape[0], dtype=np.int32)
    queue = np.empty(template.shape[0], dtype=np.int32)
    for s in range(sources.shape[0]):
        field = out[s]
        p0 = sources[s]
        if template[p0] != _UNSEEN:  # the source stands on an obstacle
            field[:, :] = -1
            continue
        dist[:] = template
        dist[p0] = 0
        queue[0] = p0
        head = 0
        tail = 1
        d = 0
        while head < tail:  # one BFS level per pass: every cell popped in it is at distance d
            d += 1
            end = tail
            while head < end:
                p = queue[head]
                head += 1
                for q in (p + width, p - width, p - 1, p + 1):
                    # Branch-free push: always write, advance only for an unseen cell. Whether a
                    # neighbour is new is a coin flip to the branch predictor; a select is not.
                    v = dist[q]
                    new = v == _UNSEEN
                    dist[q] = d if new else v
                    queue[tail] = q
                    tail += new
        for r in range(n_rows):
            base = (r + 1) * width + 1
            for c in range(n_cols):
                v = dist[base + c]
                field[r, c] = v if v >= 0 else -1


def _longest_bound(template: np.ndarray, n_cols: int) -> int:  # pragma: no cover - compiled
    """An upper bound on every BFS distance of the padded grid ``template`` (see :func:`_bfs_block`).

    One BFS from the first cell of each connected component: its eccentricity ``e``
    bounds the component's diameter by ``2 e`` (triangle inequality), and the
    component's size minus one bounds it too.
    """
    width = n_cols + 2
    dist = template.copy()
    queue = np.empty(template.shape[0], dtype=np.int32)
    bound = 0
    for p0 in range(template.shape[0]):
        if dist[p0] != _UNSEEN:
            continue
        dist[p0] = 0
        queue[0] = p0
        head = 0
        tail = 1
        d = 0
        while head < tail:
            end = tail
            while head < end:
                p = queue[head]
                head += 1
                for q in (p + width, p - width, p - 1, p + 1):  # branch-free push, as in _bfs_block
                    v = dist[q]
                    new = v == _UNSEEN
                    dist[q] = d + 1 if new else v
                    queue[tail] = q
                    tail += new
            if tail > end:
                d += 1
        bound = max(bound, min(2 * d, tail - 1))
    return bound


def _bfs_rows(template: np.ndarray, sources: np.ndarray, lo: int, hi: int, width: int, agent_at: np.ndarray,
              limit: int, out: np.ndarray) -> None:  # pragma: no cover - compiled
    """``out[i, s]``: BFS distance from padded source ``sources[s]`` to agent ``i``, for lo <= s < hi.

    -1 where agent ``i`` is unreachable or farther than ``limit``. ``agent_at[p]``
    is the agent standing on padded cell ``p`` (-1: none). Each BFS stops as soon
    as every agent is reached or at depth ``limit``: no field is written, and
    only the cells visited are reset afterwards.
    """
    dist = template.copy()
    queue = np.empty(template.shape[0], dtype=np.int32)
    n_agents = out.shape[0]
    for s in range(lo, hi):
        row = out[:, s]
        row[:] = -1
        p0 = sources[s]
        if template[p0] != _UNSEEN:
            continue
        dist[p0] = 0
        found = 0
        if agent_at[p0] >= 0:
            row[agent_at[p0]] = 0
            found += 1
        queue[0] = p0
        head = 0
        tail = 1
        d = 0
        while head < tail and found < n_agents and d < limit:
            d += 1
            end = tail
            while head < end:
                p = queue[head]
                head += 1
                for q in (p + width, p - width, p - 1, p + 1):  # branch-free push, as in _bfs_block
                    v = dist[q]
                    new = v == _UNSEEN
                    dist[q] = d if new else v
                    queue[tail] = q
                    tail += new
                    a = agent_at[q]
                    if a >= 0 and new:  # agents are few: the first test is the predictable one
                        row[a] = d
                        found += 1
        for x in range(tail):
            dist[queue[x]] = _UNSEEN


def _nearest(template: np.ndarray, width: int, sources: np.ndarray,
             targets: np.ndarray) -> int:  # pragma: no cover - compiled
    """Largest distance from a ``targets`` cell to its nearest ``sources`` cell (padded flat cells),
    or -1 when some target reaches no source. One BFS from all sources at once."""
    dist = template.copy()
    queue = np.empty(template.shape[0], dtype=np.int32)
    tail = 0
    for p in sources:
        if dist[p] == _UNSEEN:
            dist[p] = 0
            queue[tail] = p
            tail += 1
    head = 0
    d = 0
    while head < tail:
        d += 1
        end = tail
        while head < end:
            p = queue[head]
            head += 1
            for q in (p + width, p - width, p - 1, p + 1):  # branch-free push, as in _bfs_block
                v = dist[q]
                new = v == _UNSEEN
                dist[q] = d if new else v
                queue[tail] = q
                tail += new
    worst = 0
    for p in targets:
        if dist[p] < 0:
            return -1
        worst = max(worst, dist[p])
    return worst


@functools.cache
def _kernels() -> tuple[Any, Any, Any, Any]:
    """:func:`_bfs_block`, :func:`_longest_bound`, :func:`_bfs_rows` and :func:`_nearest` compiled by
    numba (or loaded from its on-disk cache), on first use."""
    import numba

    jit = numba.njit(cache=True, nogil=True)
    return jit(_bfs_block), jit(_longest_bound), jit(_bfs_rows), jit(_nearest)


#: Sources per block of :func:`cell_major_fields`: one block's fields stay in cache while they are scattered.
_CELL_BLOCK = 32


def _place(block: np.ndarray, out: np.ndarray, col0: int) -> None:  # pragma: no cover - compiled
    """``out[c, col0 + i] = block[i, c]``: a block of goal-major fields (flat) into the cell-major array."""
    b = block.shape[0]
    for c in range(block.shape[1]):
        row = out[c]
        for i in range(b):
            row[col0 + i] = block[i, c]


@functools.cache
def _place_kernel() -> Any:
    """:func:`_place` compiled by numba (or loaded from its on-disk cache), on first use."""
    import numba

    return numba.njit(cache=True, nogil=True)(_place)


def padded_grid(blocked: np.ndarray) -> np.ndarray:
    """The flattened padded grid every BFS kernel here starts from (and :mod:`goalassign.execution.beliefs`' one).

    ``blocked`` is ``(rows, cols)`` bool; the result is ``(rows + 2) * (cols + 2)`` int32: -1 on obstacles
    and the one-cell border around the grid (so no kernel checks bounds), -2 on free cells (unseen)."""
    n_rows, n_cols = blocked.shape
    template = np.full((n_rows + 2, n_cols + 2), -1, dtype=np.int32)
    template[1:-1, 1:-1][~blocked] = _UNSEEN
    return template.ravel()


def field_dtype(obstacles: np.ndarray) -> np.dtype[Any]:
    """Smallest signed integer type that holds every BFS distance of this grid (and -1).

    A shortest path visits each free cell at most once, so no distance exceeds the
    number of free cells minus one; when that does not settle it, one BFS per
    connected component bounds each component's diameter by twice an
    eccentricity (about the cost of one distance field).
    """
    blocked = np.asarray(obstacles, dtype=bool)
    longest = int(blocked.size - np.count_nonzero(blocked)) - 1
    if longest > np.iinfo(np.int8).max:
        longest = min(longest, int(_kernels()[1](padded_grid(blocked), blocked.shape[1])))
    for dt in (np.int8, np.int16):
        if longest <= np.iinfo(dt).max:
            return np.dtype(dt)
    return np.dtype(np.int32)


def distance_fields(obstacles: np.ndarray, sources: np.ndarray, dtype: Any = np.int32) -> np.ndarray:
    """BFS distance from each source cell to every cell.

    ``obstacles`` is a ``(N, N)`` bool mask, ``sources`` a ``(m, 2)`` array of
    ``(row, col)``. Returns ``(m, N, N)`` of ``dtype`` (``int32`` unless told;
    it must hold the grid's largest distance, see :func:`field_dtype`);
    obstacle cells, unreachable cells and fields of sources standing on an
    obstacle hold :data:`UNREACHABLE`.
    """
    blocked = np.asarray(obstacles, dtype=bool)
    n_rows, n_cols = blocked.shape
    template = padded_grid(blocked)
    src = np.asarray(sources, dtype=np.int64).reshape(-1, 2)
    padded = np.ascontiguousarray((src[:, 0] + 1) * (n_cols + 2) + src[:, 1] + 1)
    out = np.empty((src.shape[0], n_rows, n_cols), dtype=dtype)
    m = src.shape[0]
    if not m:
        return out
    bfs_block = _kernels()[0]
    threads = m // _SOURCES_PER_THREAD
    if threads > 1:
        threads = min(os.cpu_count() or 1, threads)
    if threads > 1:
        # The kernel releases the GIL: split the sources into contiguous blocks, one per thread.
        # (Threads rather than numba.prange: safe to call from several threads at once and after fork.)
        bounds = np.linspace(0, m, threads + 1).astype(int)
        with ThreadPoolExecutor(threads) as pool:
            list(pool.map(lambda ab: bfs_block(template, n_cols, padded[ab[0]:ab[1]], out[ab[0]:ab[1]]),
                          zip(bounds[:-1], bounds[1:], strict=True)))
    else:
        bfs_block(template, n_cols, padded, out)
    return out


def cell_major_fields(obstacles: np.ndarray, sources: np.ndarray, dtype: Any = np.int32) -> np.ndarray:
    """:func:`distance_fields` in cell-major order: ``(N*N, m)``, ``out[r * N + c, s]`` = distance from source ``s``.

    The simulation's greedy ranking reads every goal's distance from one cell at a
    time, so it wants this layout. Computed in blocks of :data:`_CELL_BLOCK` sources
    (their goal-major fields in a small buffer, then scattered into the rows), never
    as the whole goal-major array: half the memory of fields plus a transposed copy.
    """
    blocked = np.asarray(obstacles, dtype=bool)
    n_rows, n_cols = blocked.shape
    template = padded_grid(blocked)
    src = np.asarray(sources, dtype=np.int64).reshape(-1, 2)
    padded = np.ascontiguousarray((src[:, 0] + 1) * (n_cols + 2) + src[:, 1] + 1)
    m = src.shape[0]
    out = np.empty((n_rows * n_cols, m), dtype=dtype)
    if not m:
        return out
    bfs_block, place = _kernels()[0], _place_kernel()

    def work(lo: int, hi: int) -> None:
        block = np.empty((min(_CELL_BLOCK, hi - lo), n_rows, n_cols), dtype=dtype)
        for g0 in range(lo, hi, _CELL_BLOCK):
            g1 = min(hi, g0 + _CELL_BLOCK)
            part = block[: g1 - g0]
            bfs_block(template, n_cols, padded[g0:g1], part)
            place(part.reshape(g1 - g0, n_rows * n_cols), out, g0)

    threads = m // _SOURCES_PER_THREAD
    if threads > 1:
        threads = min(os.cpu_count() or 1, threads)
    if threads > 1:  # whole blocks per thread; each thread writes its own columns
        n_blocks = -(-m // _CELL_BLOCK)
        bounds = [min(m, b * _CELL_BLOCK) for b in np.linspace(0, n_blocks, threads + 1).astype(int).tolist()]
        with ThreadPoolExecutor(threads) as pool:
            list(pool.map(lambda ab: work(*ab), zip(bounds[:-1], bounds[1:], strict=True)))
    else:
        work(0, m)
    return out


def distance_field(obstacles: np.ndarray, source: tuple[int, int]) -> np.ndarray:
    """BFS distance from one cell (see :func:`distance_fields`)."""
    return distance_fields(obstacles, np.asarray([source]))[0]


def goal_rows(obstacles: np.ndarray, goals: np.ndarray, agents: np.ndarray, limit: int | None = None) -> np.ndarray:
    """The agent-goal matrix ``(k_agents, k_goals)`` int32 straight from BFS, without distance fields.

    Equals ``agent_goal_matrix(distance_fields(obstacles, goals), agents)``, except
    that with ``limit`` every distance above it is :data:`UNREACHABLE` too (each
    BFS stops at that depth). Each BFS also stops once it has reached every agent,
    and writes k numbers instead of a field of N*N: memory is O(k^2 + N^2) (what
    ``solve`` needs, not the simulation).
    """
    blocked = np.asarray(obstacles, dtype=bool)
    n_rows, n_cols = blocked.shape
    width = n_cols + 2
    template = padded_grid(blocked)
    g = np.asarray(goals, dtype=np.int64).reshape(-1, 2)
    a = np.asarray(agents, dtype=np.int64).reshape(-1, 2)
    sources = np.ascontiguousarray((g[:, 0] + 1) * width + g[:, 1] + 1)
    agent_at = np.full(template.shape[0], -1, dtype=np.int64)
    agent_at[(a[:, 0] + 1) * width + a[:, 1] + 1] = np.arange(a.shape[0])
    tiny = _tiny(g.shape[0] * blocked.size, blocked.size)
    if tiny or np.unique(agent_at[agent_at >= 0]).size != a.shape[0]:  # tiny, or two agents on one cell
        dense = agent_goal_matrix(_fields_numpy(blocked, g) if tiny else distance_fields(blocked, g), a)
        return dense if limit is None else np.where(dense > limit, UNREACHABLE, dense).astype(np.int32)
    depth = np.iinfo(np.int32).max if limit is None else int(limit)
    out = np.empty((a.shape[0], g.shape[0]), dtype=np.int32)
    m = g.shape[0]
    if m:
        bfs_rows = _kernels()[2]
        threads = m // _SOURCES_PER_THREAD
        if threads > 1:
            threads = min(os.cpu_count() or 1, threads)
        bounds = np.linspace(0, m, max(threads, 1) + 1).astype(int).tolist()
        if threads > 1:  # each thread fills the columns of its block of goals
            with ThreadPoolExecutor(threads) as pool:
                list(pool.map(lambda ab: bfs_rows(template, sources, ab[0], ab[1], width, agent_at, depth, out),
                              zip(bounds[:-1], bounds[1:], strict=True)))
        else:
            bfs_rows(template, sources, 0, m, width, agent_at, depth, out)
    return out


def bottleneck_lower_bound(obstacles: np.ndarray, goals: np.ndarray, agents: np.ndarray) -> int | None:
    """A lower bound on the bottleneck (Optimal) value, from two multi-source BFS (no fields).

    Every agent needs some goal and every goal some agent, so the value is at least
    the largest distance from an agent to its nearest goal and from a goal to its
    nearest agent. None when some agent reaches no goal or some goal no agent
    (no complete assignment).
    """
    blocked = np.asarray(obstacles, dtype=bool)
    width = blocked.shape[1] + 2
    g = np.asarray(goals, dtype=np.int64).reshape(-1, 2)
    a = np.asarray(agents, dtype=np.int64).reshape(-1, 2)
    if _tiny(g.shape[0] * blocked.size, blocked.size):  # from the goals' fields: the grid is undirected
        m = agent_goal_matrix(_fields_numpy(blocked, g), a).astype(np.int64)
        if not m.size:
            return 0 if a.shape[0] == g.shape[0] == 0 else None
        m[m == UNREACHABLE] = np.iinfo(np.int64).max
        lb = max(int(m.min(axis=1).max()), int(m.min(axis=0).max()))
        return None if lb == np.iinfo(np.int64).max else lb
    template = padded_grid(blocked)
    gp = np.ascontiguousarray((g[:, 0] + 1) * width + g[:, 1] + 1)
    ap = np.ascontiguousarray((a[:, 0] + 1) * width + a[:, 1] + 1)
    nearest = _kernels()[3]
    to_goal, to_agent = nearest(template, width, gp, ap), nearest(template, width, ap, gp)
    if to_goal < 0 or to_agent < 0:
        return None
    return max(int(to_goal), int(to_agent))


def agent_goal_matrix(fields: np.ndarray, agents: np.ndarray) -> np.ndarray:
    """``(k_agents, k_goals)`` ``int32`` distances, from goal fields ``(k_goals, N, N)``."""
    a = np.asarray(agents, dtype=np.int64).reshape(-1, 2)
    return np.ascontiguousarray(fields[:, a[:, 0], a[:, 1]].T, dtype=np.int32)


class Distances:
    """Goal distance fields of a scenario and its agent-goal matrix.

    ``fields[g]`` is the BFS field from goal ``g`` (dtype :func:`field_dtype`);
    ``matrix[i, g]`` the distance from agent ``i``'s start cell to goal ``g``
    (``int32``).

    ``layout="cell"`` computes the same distances in cell-major order instead
    (:attr:`cellmajor`, :func:`cell_major_fields`), which is what the compiled
    greedy simulation reads; :attr:`fields` is then a strided view of it (no
    copy, the same numbers, slower to scan one goal's field).
    """

    _fields: np.ndarray | None = None
    _cellmajor: np.ndarray | None = None

    def __init__(self, scenario: Scenario, layout: Literal["goal", "cell"] = "goal") -> None:
        dtype = field_dtype(scenario.obstacles)
        cells = scenario.size * scenario.size
        # The fields themselves plus one padded int32 scratch grid per BFS thread.
        need = scenario.k * cells * dtype.itemsize + 4 * (scenario.size + 2) ** 2 * 4
        limit = field_memory_limit()
        if need > limit:
            raise InputError(
                f"{scenario.k} goals on a {scenario.size}x{scenario.size} grid need "
                f"{need / 2**30:.1f} GiB of {dtype.name} distance fields; the limit here is "
                f"{limit / 2**30:.1f} GiB (the smaller of {MAX_FIELD_BYTES / 2**30:.0f} GiB and half of this "
                "machine's memory)"
            )
        self.scenario = scenario
        if layout == "cell":
            self._cellmajor = cell_major_fields(scenario.obstacles, scenario.goals, dtype)
            a = scenario.agents
            self.matrix = np.ascontiguousarray(self._cellmajor[a[:, 0] * scenario.size + a[:, 1]], dtype=np.int32)
        else:
            self.fields = distance_fields(scenario.obstacles, scenario.goals, dtype)
            self.matrix = agent_goal_matrix(self.fields, scenario.agents)

    @classmethod
    def from_fields(cls, scenario: Scenario, fields: np.ndarray) -> Distances:
        """The distances of ``scenario`` whose goal fields are already at hand (a world that changed
        during an episode: :mod:`goalassign.execution.changes`); nothing is recomputed."""
        out = cls.__new__(cls)
        out.scenario = scenario
        out.fields = fields
        out.matrix = agent_goal_matrix(fields, scenario.agents)
        return out

    @property
    def fields(self) -> np.ndarray:
        """``(goals, N, N)``: the BFS field of each goal."""
        if self._fields is None:
            if self._cellmajor is None:
                raise AttributeError("these Distances have no fields")
            n = self.scenario.size
            view = self._cellmajor.T.reshape(-1, n, n)  # splitting an axis: a view, never a copy
            assert np.shares_memory(view, self._cellmajor)
            self._fields = view
        return self._fields

    @fields.setter
    def fields(self, value: np.ndarray) -> None:
        self._fields = value
        self._cellmajor = None  # new fields: a cell-major copy of the old ones would be wrong

    @property
    def cellmajor(self) -> np.ndarray | None:
        """``(N*N, goals)`` distances when computed in that layout (``layout="cell"``), else None."""
        return self._cellmajor

    def at(self, goal: int, cell: tuple[int, int] | np.ndarray) -> int:
        """Distance from ``cell`` to goal ``goal`` (:data:`UNREACHABLE` if none)."""
        return int(self.fields[goal, int(cell[0]), int(cell[1])])

    def row(self, cell: tuple[int, int] | np.ndarray) -> np.ndarray:
        """Distances from ``cell`` to every goal."""
        return self.fields[:, int(cell[0]), int(cell[1])]

    @functools.cached_property
    def optimal_makespan(self) -> int | None:
        """The bottleneck (Optimal) value of :attr:`matrix`, None if infeasible; computed once."""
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
