"""Centralized assignment solvers: plain functions over an agent-goal distance matrix.

Every solver takes an int matrix ``D`` (rows = agents, columns = goals,
``rows <= columns``) in which :data:`UNREACHABLE` (-1) marks a pair with no
path, and returns an :class:`Assignment`. The marker is defined here, where the
matrices are read, and re-exported by :mod:`goalassign.distance`, whose arrays
use it: distance depends on this module (for :func:`bottleneck_value`), not
the other way round.

* :func:`optimal` — linear bottleneck assignment (minimise the largest
  distance), ties broken by the smallest total distance. Polynomial: a search
  (gallop up from a lower bound, then bisect) over the distinct distance
  values, each probe a bipartite matching by augmenting paths (numba, warm
  started from the previous probe; scipy's Hopcroft-Karp took 68 s on one
  tight 2000x2000 threshold graph), then a linear sum assignment (scipy's
  algorithm, compiled here: :func:`_lsa`) on the matrix restricted to the bottleneck.
* :func:`optimal_sparse` — the same bottleneck and least sum for large matrices: the
  sum step is a sparse min-sum matching (scipy's LAPJVsp) over the entries at or below
  the bottleneck; ties among least-sum assignments may fall differently (the lifelong
  schedulers' ``optimal``).
* :func:`min_sum` — the Hungarian / LSA assignment (smallest total distance).
* :func:`brute_force` — all permutations, for ``k <= 8``; the tests' oracle.

A matrix with no complete assignment over finite entries gives
``Assignment(feasible=False, ...)`` holding a maximum partial matching, never an
exception.

numba is imported on first use, scipy only by :func:`optimal_sparse`. The linear sum assignment is
``scipy.optimize.linear_sum_assignment``'s algorithm step for step in integers
(:func:`_lsa_arrays`, compiled on first use): the same assignment,
ties included, without the 0.3-0.6 s of importing ``scipy.optimize``. A small
matrix (at most :data:`TINY_CELLS` entries) in a process that has not loaded
numba yet is solved in plain Python (the same matching code uncompiled, and
:func:`_lsa_arrays` uncompiled), sparing a small ``goalassign solve`` numba's 0.5 s start.
``tests/test_solvers.py`` checks all three against scipy and each other.
"""

from __future__ import annotations

import functools
import itertools
import sys
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

#: Marker for "no path" in every distance array of this package (also :data:`goalassign.distance.UNREACHABLE`).
UNREACHABLE: int = -1
BRUTE_FORCE_MAX_K = 8
#: Largest matrix (agents x goals entries) solved in plain Python while numba is not loaded.
TINY_CELLS = 256


def _tiny(size: int) -> bool:
    """Whether a matrix of ``size`` entries is solved in plain Python (see the module docstring).

    Once numba is loaded (a simulation, a large world), the compiled path costs
    nothing more to start, so every matrix takes it.
    """
    return size <= TINY_CELLS and "numba" not in sys.modules


@dataclass(frozen=True, eq=False)
class Assignment:
    """Result of a solver.

    ``goal_of[i]`` is the goal (column) of agent ``i``, or -1 when unassigned
    (only when ``feasible`` is False). ``makespan`` is the largest assigned
    distance (the bottleneck value) and ``sum_of_costs`` the total; both are
    ``None`` for an infeasible matrix.
    """

    goal_of: np.ndarray
    makespan: int | None
    sum_of_costs: int | None
    feasible: bool
    solver: str

    def as_dict(self, labels: bool = True) -> dict[str, str | int | None]:
        """``{"1": "A", ...}`` (agent numbers from 1, goal letters), or goal indices."""
        from .world import goal_label

        out: dict[str, str | int | None] = {}
        for i, g in enumerate(self.goal_of.tolist()):
            if g < 0:
                out[str(i + 1)] = None
            else:
                out[str(i + 1)] = goal_label(g) if labels else int(g)
        return out


def _check(D: np.ndarray, narrow: bool = False) -> np.ndarray:
    """``D`` as a validated int64 matrix (or, with ``narrow``, in its own signed type when it is int8-int32:
    a k=10,000 matrix is 0.4 GB as int32, 0.8 GB as int64)."""
    m = np.asarray(D)
    if m.ndim != 2:
        raise ValueError(f"distance matrix must be 2-D, got shape {m.shape}")
    if m.shape[0] > m.shape[1]:
        raise ValueError(f"more agents than goals: shape {m.shape}")
    if m.size and not np.issubdtype(m.dtype, np.integer) and (
        not np.all(np.isfinite(m)) or not np.all(m == np.round(m))
    ):
        raise ValueError("distance matrix must hold integers (UNREACHABLE = -1 for no path)")
    if not (narrow and m.dtype in (np.int8, np.int16, np.int32)):
        m = m.astype(np.int64, copy=False)
    if m.size and (m < UNREACHABLE).any():
        raise ValueError("distances must be >= 0, or UNREACHABLE (-1)")
    return m


def assignment_cost(D: np.ndarray, goal_of: np.ndarray) -> tuple[int | None, int | None]:
    """(max, sum) of the distances of a complete assignment; (None, None) if any pair is unreachable."""
    g = np.asarray(goal_of, dtype=np.int64)
    if g.size == 0:
        return 0, 0
    if (g < 0).any():
        return None, None
    vals = np.asarray(D)[np.arange(len(g)), g].astype(np.int64)  # the k assigned entries, not a copy of D
    if (vals == UNREACHABLE).any():
        return None, None
    return int(vals.max()), int(vals.sum())


def _augment(indptr: np.ndarray, indices: np.ndarray, owner: np.ndarray, stop_early: bool) -> bool:  # pragma: no cover
    """Kuhn's augmenting paths on a CSR bipartite graph (rows -> columns), in place.

    ``owner[j]`` is the row matched to column ``j`` (-1: free) and may hold a
    warm start (any matching of this graph). Returns whether every row ends up
    matched; with ``stop_early`` it returns at the first row that cannot be
    (no augmenting path now means none later), otherwise the matching left in
    ``owner`` is maximum. O(rows x edges) in the worst case, never worse.
    Compiled by :func:`_compiled_augment`; tiny graphs run this plain-Python original.
    """
    k = indptr.shape[0] - 1
    n = owner.shape[0]
    col_of = np.full(k, -1, dtype=np.int64)
    for j in range(n):
        if owner[j] >= 0:
            col_of[owner[j]] = j
    for i in range(k):  # greedy start for the rows still free
        if col_of[i] < 0:
            for p in range(indptr[i], indptr[i + 1]):
                if owner[indices[p]] < 0:
                    owner[indices[p]] = i
                    col_of[i] = indices[p]
                    break
    seen = np.zeros(n, dtype=np.int64)
    rows = np.empty(k, dtype=np.int64)  # DFS stack: the row at each depth,
    nxt = np.empty(k, dtype=np.int64)  # the next edge it tries,
    via = np.empty(k, dtype=np.int64)  # and the column it took
    complete = True
    for root in range(k):
        if col_of[root] >= 0:
            continue
        depth = 0
        rows[0] = root
        nxt[0] = indptr[root]
        found = False
        while depth >= 0 and not found:
            i = rows[depth]
            p = nxt[depth]
            end = indptr[i + 1]
            while p < end and seen[indices[p]] == root + 1:
                p += 1
            if p == end:
                depth -= 1
                continue
            j = indices[p]
            seen[j] = root + 1
            nxt[depth] = p + 1
            via[depth] = j
            if owner[j] < 0:
                found = True
            else:
                depth += 1
                rows[depth] = owner[j]
                nxt[depth] = indptr[owner[j]]
        if not found:
            complete = False
            if stop_early:
                return False
            continue
        for d in range(depth + 1):
            owner[via[d]] = rows[d]
            col_of[rows[d]] = via[d]
    return complete


@functools.cache
def _compiled_augment() -> Any:
    """:func:`_augment` compiled by numba (or loaded from its on-disk cache), on first use."""
    import numba

    return numba.njit(cache=True, nogil=True)(_augment)


def _augmenter(size: int) -> Any:
    return _augment if _tiny(size) else _compiled_augment()


def _csr(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(indptr, indices) of a dense boolean mask."""
    rows, cols = np.nonzero(mask)
    indptr = np.zeros(mask.shape[0] + 1, dtype=np.int64)
    np.cumsum(np.bincount(rows, minlength=mask.shape[0]), out=indptr[1:])
    return indptr, cols.astype(np.int64)


def _saturates_rows(mask: np.ndarray, owner: np.ndarray) -> bool:
    """Whether ``mask`` has a matching covering every row; ``owner`` is a warm start, updated."""
    indptr, indices = _csr(mask)
    return bool(_augmenter(mask.size)(indptr, indices, owner, True))


def _matching(mask: np.ndarray) -> np.ndarray:
    """Maximum bipartite matching: column of each row, -1 if unmatched."""
    owner = np.full(mask.shape[1], -1, dtype=np.int64)
    indptr, indices = _csr(mask)
    _augmenter(mask.size)(indptr, indices, owner, False)
    goal_of = np.full(mask.shape[0], -1, dtype=np.int64)
    matched = np.flatnonzero(owner >= 0)
    goal_of[owner[matched]] = matched
    return goal_of


def _infeasible(finite: np.ndarray, solver: str) -> Assignment:
    return Assignment(_matching(finite), None, None, False, solver)


#: Larger than any reduced cost of :func:`_lsa_arrays` (scipy's INFINITY).
_LSA_INF = 1 << 62


def _lsa_arrays(cost: np.ndarray, col4row: np.ndarray) -> bool:  # pragma: no cover - compiled
    """``linear_sum_assignment(cost)[1]`` for an int64 ``cost`` with rows <= columns, into ``col4row``;
    False if infeasible. Compiled by :func:`_compiled_lsa`; tiny matrices run this plain-Python original.

    scipy's algorithm (``rectangular_lsap.cpp``: Crouse's shortest augmenting
    path, one row at a time, columns scanned from the last, a tie for the
    lowest reduced cost going to a free column) step for step, in exact integer
    arithmetic where scipy uses float64 (exact too on these costs; scipy's
    shift by the smallest entry changes no comparison), so the assignment is
    the same one, ties included. Costs must be below 2**61 in absolute value
    (they are distances, and a bound on their sum).
    """
    nr, nc = cost.shape
    u = np.zeros(nr, dtype=np.int64)
    v = np.zeros(nc, dtype=np.int64)
    spc = np.empty(nc, dtype=np.int64)
    path = np.full(nc, -1, dtype=np.int64)
    row4col = np.full(nc, -1, dtype=np.int64)
    seen_rows = np.zeros(nr, dtype=np.bool_)
    seen_cols = np.zeros(nc, dtype=np.bool_)
    remaining = np.empty(nc, dtype=np.int64)
    col4row[:] = -1
    for cur in range(nr):
        spc[:] = _LSA_INF
        seen_rows[:] = False
        seen_cols[:] = False
        for it in range(nc):
            remaining[it] = nc - it - 1
        n_rem = nc
        min_val = 0
        i = cur
        sink = -1
        while sink == -1:
            index = -1
            lowest = _LSA_INF
            seen_rows[i] = True
            ui = u[i]
            for it in range(n_rem):
                j = remaining[it]
                r = min_val + cost[i, j] - ui - v[j]
                if r < spc[j]:
                    path[j] = i
                    spc[j] = r
                if spc[j] < lowest or (spc[j] == lowest and row4col[j] == -1):
                    lowest = spc[j]
                    index = it
            min_val = lowest
            if min_val >= _LSA_INF:
                return False
            j = remaining[index]
            if row4col[j] == -1:
                sink = j
            else:
                i = row4col[j]
            seen_cols[j] = True
            n_rem -= 1
            remaining[index] = remaining[n_rem]
        u[cur] += min_val
        for r_ in range(nr):
            if seen_rows[r_] and r_ != cur:
                u[r_] += min_val - spc[col4row[r_]]
        for j in range(nc):
            if seen_cols[j]:
                v[j] -= min_val - spc[j]
        j = sink
        while True:
            r_ = path[j]
            row4col[j] = r_
            nxt = col4row[r_]
            col4row[r_] = j
            j = nxt
            if r_ == cur:
                break
    return True


@functools.cache
def _compiled_lsa() -> Any:
    """:func:`_lsa_arrays` compiled by numba (or loaded from its on-disk cache), on first use."""
    import numba

    return numba.njit(cache=True, nogil=True)(_lsa_arrays)


def _lsa(cost: np.ndarray) -> np.ndarray:
    """Column of each row of the min-sum assignment of ``cost`` (int, rows <= columns), exactly as
    ``scipy.optimize.linear_sum_assignment`` assigns it, without importing scipy (0.3-0.6 s)."""
    goal_of = np.empty(cost.shape[0], dtype=np.int64)
    run = _lsa_arrays if _tiny(cost.size) else _compiled_lsa()
    if not run(np.ascontiguousarray(cost, dtype=np.int64), goal_of):
        raise ValueError("cost matrix is infeasible")
    return goal_of


def bottleneck_value(D: np.ndarray) -> int | None:
    """The linear bottleneck assignment value of ``D`` (None if infeasible)."""
    m = _check(D, narrow=True)
    if m.shape[0] == 0:
        return 0
    return _bottleneck(m, m != UNREACHABLE)


def _distinct(values: np.ndarray) -> np.ndarray:
    """Sorted distinct values of a non-negative int array (a counting pass when they are small)."""
    if values.size == 0:
        return values
    top = int(values.max())
    if top <= 4 * values.size + 1024:
        return np.flatnonzero(np.bincount(values, minlength=top + 1)).astype(np.int64)
    return np.unique(values)


def _gallop(m: np.ndarray, finite: np.ndarray) -> tuple[np.ndarray, np.ndarray, int, int, np.ndarray] | None:
    """The bottleneck search's first half: the sorted distinct finite values, and the indices ``lo <= hi`` of
    the values that bracket the answer, galloping up from a lower bound; None if no threshold covers every row.

    Read as unsigned, UNREACHABLE (-1) is the largest value of ``m``'s type: minima and thresholds over finite
    entries need no masked copy of ``m``. Returns ``(unsigned view, values, lo, hi, warm)``: ``values[hi]``
    covers every row, nothing below ``values[lo]`` does, and ``warm`` is the matching of the largest infeasible
    threshold probed (still a matching at any larger threshold, so each later probe starts from it).
    """
    unsigned = m.view(np.dtype(f"u{m.itemsize}"))
    big = int(np.iinfo(unsigned.dtype).max)
    row_min = unsigned.min(axis=1)
    if (row_min == big).any():
        return None  # an agent reaches no goal
    # Lower bound: every agent needs some goal (and, when square, every goal some agent).
    lb = int(row_min.max())
    if m.shape[0] == m.shape[1]:
        col_min = unsigned.min(axis=0)
        if (col_min == big).any():
            return None
        lb = max(lb, int(col_min.max()))
    values = _distinct(m[finite])
    lo = int(np.searchsorted(values, lb))
    hi = len(values) - 1
    # Gallop up from the lower bound (the answer is usually at or near it). The last gallop probe is the
    # largest value, so an infeasible matrix is found on the way.
    warm = np.full(m.shape[1], -1, dtype=np.int64)
    step = 1
    probe = lo
    while True:
        trial = warm.copy()
        if _saturates_rows(unsigned <= int(values[probe]), trial):
            return unsigned, values, lo, probe, warm
        if probe == hi:
            return None
        warm = trial
        lo = probe + 1
        probe = min(hi, probe + step)
        step *= 2


def _bottleneck(m: np.ndarray, finite: np.ndarray) -> int | None:
    """Smallest threshold t such that the pairs with finite distance <= t cover every row; None if none
    (:func:`_gallop`, then bisect, each probe a warm-started matching)."""
    found = _gallop(m, finite)
    if found is None:
        return None
    unsigned, values, lo, hi, warm = found
    while lo < hi:
        mid = (lo + hi) // 2
        trial = warm.copy()
        if _saturates_rows(unsigned <= int(values[mid]), trial):
            hi = mid
        else:
            warm = trial
            lo = mid + 1
    return int(values[lo])


def optimal(D: np.ndarray) -> Assignment:
    """Min-max (bottleneck) assignment, ties broken by the smallest sum, then as LSA returns it."""
    m = _check(D, narrow=True)
    finite = m != UNREACHABLE
    if m.shape[0] == 0:
        return Assignment(np.zeros(0, dtype=np.int64), 0, 0, True, "optimal")
    t = _bottleneck(m, finite)
    if t is None:
        return _infeasible(finite, "optimal")
    allowed = m.view(np.dtype(f"u{m.itemsize}")) <= t  # finite and <= t (UNREACHABLE is the top unsigned value)
    big = (int(m.max()) + 1) * m.shape[0] + 1
    goal_of = _lsa(np.where(allowed, m, np.int64(big)))
    mk, total = assignment_cost(m, goal_of)
    assert mk == t, "bottleneck-restricted LSA left the bottleneck"
    return Assignment(goal_of, mk, total, True, "optimal")


def _edges(unsigned: np.ndarray, top: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rows, columns and values of the entries ``<= top`` of an unsigned view, in row-major order."""
    rows, cols = np.nonzero(unsigned <= top)
    return rows.astype(np.int64), cols.astype(np.int64), unsigned[rows, cols].astype(np.int64)


def _bottleneck_edges(m: np.ndarray) -> tuple[int, tuple[np.ndarray, np.ndarray, np.ndarray]] | None:
    """:func:`_bottleneck`'s value (the same search: :func:`_gallop`, then bisect, each probe a warm-started
    matching) with the entries at or below it; None if no matching covers every row.

    The gallop's probes read the matrix; the first threshold that covers every row bounds the answer, so its
    entries are taken out once and the bisection's probes filter that edge list instead of the matrix.
    """
    found = _gallop(m, m != UNREACHABLE)
    if found is None:
        return None
    unsigned, values, lo, hi, warm = found
    rows, cols, vals = _edges(unsigned, int(values[hi]))
    augment = _augmenter(m.size)
    while lo < hi:
        mid = (lo + hi) // 2
        keep = vals <= int(values[mid])
        indptr = np.zeros(m.shape[0] + 1, dtype=np.int64)
        np.cumsum(np.bincount(rows[keep], minlength=m.shape[0]), out=indptr[1:])
        trial = warm.copy()
        if augment(indptr, cols[keep], trial, True):
            hi = mid
        else:
            warm, lo = trial, mid + 1
    t = int(values[lo])
    keep = vals <= t
    return t, (rows[keep], cols[keep], vals[keep])


def optimal_sparse(D: np.ndarray) -> Assignment:
    """:func:`optimal`'s problem for large matrices: the same bottleneck value, and the least sum among the
    assignments that reach it, by a sparse min-sum matching over the entries at or below the bottleneck.

    The bottleneck search is :func:`_bottleneck`'s; the sum step is scipy's
    ``min_weight_full_bipartite_matching`` (LAPJVsp) on those entries (each plus one, so that a zero
    distance is an edge), instead of a dense LSA of the whole matrix: on the warehouse's first
    2,500 x 3,750 matrix 13 % of the entries are at or below the bottleneck. Makespan and sum equal
    :func:`optimal`'s; where several assignments have that sum, the one returned may differ. Imports
    scipy (on first use).
    """
    m = _check(D, narrow=True)
    if m.shape[0] == 0:
        return Assignment(np.zeros(0, dtype=np.int64), 0, 0, True, "optimal")
    found = _bottleneck_edges(m)
    if found is None:
        return _infeasible(m != UNREACHABLE, "optimal")
    t, (rows, cols, vals) = found
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import min_weight_full_bipartite_matching

    graph = csr_matrix((vals.astype(np.float64) + 1.0, (rows, cols)), shape=m.shape)
    r, c = min_weight_full_bipartite_matching(graph)
    goal_of = np.full(m.shape[0], -1, dtype=np.int64)
    goal_of[r] = c
    mk, total = assignment_cost(m, goal_of)
    assert mk == t and (goal_of >= 0).all(), "the sparse matching left the bottleneck"
    return Assignment(goal_of, mk, total, True, "optimal")


def min_sum(D: np.ndarray) -> Assignment:
    """Minimum total distance (Hungarian / LSA); its makespan is reported too."""
    m = _check(D)
    finite = m != UNREACHABLE
    if m.shape[0] == 0:
        return Assignment(np.zeros(0, dtype=np.int64), 0, 0, True, "min-sum")
    big = int(max(int(m.max()), 0) + 1) * m.shape[0] + 1
    goal_of = _lsa(np.where(finite, m, big))
    mk, total = assignment_cost(m, goal_of)
    if mk is None:
        return _infeasible(finite, "min-sum")
    return Assignment(goal_of, mk, total, True, "min-sum")


def brute_force(D: np.ndarray) -> Assignment:
    """Exhaustive search over all assignments (k <= 8): min max, then min sum, then lexicographic."""
    m = _check(D)
    k, n = m.shape
    if k > BRUTE_FORCE_MAX_K or n > BRUTE_FORCE_MAX_K + 2:
        raise ValueError(f"brute_force is limited to k <= {BRUTE_FORCE_MAX_K} (got {k}x{n})")
    if k == 0:
        return Assignment(np.zeros(0, dtype=np.int64), 0, 0, True, "brute-force")
    perms = np.asarray(list(itertools.permutations(range(n), k)), dtype=np.int64)
    vals = m[np.arange(k), perms]  # (P, k)
    ok = (vals != UNREACHABLE).all(axis=1)
    if not ok.any():
        return _infeasible(m != UNREACHABLE, "brute-force")
    perms, vals = perms[ok], vals[ok]
    mx, sm = vals.max(axis=1), vals.sum(axis=1)
    # permutations() is lexicographic, so the first of the best is the lexicographically smallest.
    best = np.lexsort((sm, mx))[0]
    return Assignment(perms[best].copy(), int(mx[best]), int(sm[best]), True, "brute-force")


SOLVERS: dict[str, Callable[[np.ndarray], Assignment]] = {
    "optimal": optimal,
    "min-sum": min_sum,
    "brute-force": brute_force,
}


def solve(D: np.ndarray, solver: str = "optimal") -> Assignment:
    """Dispatch by name: ``optimal``, ``min-sum`` or ``brute-force``."""
    try:
        fn = SOLVERS[solver]
    except KeyError:
        raise ValueError(f"unknown solver {solver!r}; choose from {', '.join(SOLVERS)}") from None
    return fn(D)
