"""Exact solvers: optimal (bottleneck, then min sum) against the brute-force oracle, min-sum, infeasibility."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import maximum_bipartite_matching

from goalassign import solvers
from goalassign.distance import UNREACHABLE, Distances
from goalassign.generate import GeneratorSpec, generate
from goalassign.solvers import (
    Assignment,
    assignment_cost,
    bottleneck_value,
    brute_force,
    min_sum,
    optimal,
    solve,
)


def _random_matrix(rng: np.random.Generator) -> np.ndarray:
    k = int(rng.integers(1, 8))
    n = k if k == 7 else k + int(rng.integers(0, 3))  # keeps the oracle's permutations few
    top = int(rng.choice([1, 2, 3, 5, 10, 40]))  # small ranges give many ties
    m = rng.integers(0, top + 1, size=(k, n))
    m[rng.random((k, n)) < rng.choice([0.0, 0.1, 0.3, 0.6])] = UNREACHABLE
    return m


def _agree(m: np.ndarray) -> Assignment:
    a, b = optimal(m), brute_force(m)
    assert (a.feasible, a.makespan, a.sum_of_costs) == (b.feasible, b.makespan, b.sum_of_costs), m
    assert bottleneck_value(m) == b.makespan
    if a.feasible:
        assert len(set(a.goal_of.tolist())) == m.shape[0]
        assert assignment_cost(m, a.goal_of) == (a.makespan, a.sum_of_costs)
    return a


def test_optimal_equals_brute_force_on_matrices() -> None:
    rng = np.random.default_rng(2024)
    infeasible = ties = 0
    for _ in range(700):
        m = _random_matrix(rng)
        a = _agree(m)
        infeasible += not a.feasible
        ties += len(np.unique(m)) < m.size
    assert infeasible > 20 and ties > 500  # the sample exercises both


def test_optimal_equals_brute_force_on_worlds() -> None:
    specs = [
        GeneratorSpec(),  # the paper preset
        GeneratorSpec(size=6, agents=(2, 8), obstacles=(4, 14), require_reachable=False),
        GeneratorSpec(size=10, agents=(6, 8), obstacles=(10, 40)),
    ]
    infeasible = 0
    for i, spec in enumerate(specs):
        for sc in generate(spec, 200, seed=100 + i).scenarios:
            a = _agree(Distances(sc).matrix)
            infeasible += not a.feasible
    assert infeasible > 10


def test_optimal_breaks_bottleneck_ties_by_sum() -> None:
    m = np.array([[5, 1], [5, 5]])  # both assignments have max 5; the identity sums to 10, the swap to 6
    a = optimal(m)
    assert (a.makespan, a.sum_of_costs, a.goal_of.tolist()) == (5, 6, [1, 0])
    # min-sum may pay a larger makespan for a smaller sum
    m = np.array([[0, 5], [5, 9]])
    assert (optimal(m).makespan, optimal(m).sum_of_costs) == (5, 10)
    assert (min_sum(m).makespan, min_sum(m).sum_of_costs) == (9, 9)
    m = np.array([[0, 4, 9], [9, 0, 9], [4, 9, 5]])
    assert optimal(m).makespan == 5 and min_sum(m).sum_of_costs == 5


def test_min_sum_matches_lsa_and_bounds() -> None:
    rng = np.random.default_rng(7)
    for _ in range(200):
        m = rng.integers(0, 30, size=(5, 6))
        r, c = linear_sum_assignment(m)
        ms, op = min_sum(m), optimal(m)
        assert ms.sum_of_costs == int(m[r, c].sum())
        assert op.makespan is not None and ms.makespan is not None
        assert op.sum_of_costs is not None and ms.sum_of_costs is not None
        assert op.makespan <= ms.makespan and op.sum_of_costs >= ms.sum_of_costs


def test_infeasible_is_reported_not_raised() -> None:
    m = np.array([[1, UNREACHABLE, UNREACHABLE], [2, UNREACHABLE, UNREACHABLE], [3, 4, 5]])
    for fn in (optimal, min_sum, brute_force):
        a = fn(m)
        assert not a.feasible and a.makespan is None and a.sum_of_costs is None
        matched = a.goal_of[a.goal_of >= 0]
        assert len(set(matched.tolist())) == len(matched) == 2  # a maximum partial matching
        assert all(m[i, g] != UNREACHABLE for i, g in enumerate(a.goal_of) if g >= 0)
        assert None in a.as_dict().values()
    assert bottleneck_value(m) is None
    assert not optimal(np.full((3, 3), UNREACHABLE)).feasible
    assert assignment_cost(m, np.array([0, 1, 2])) == (None, None)


def test_edge_shapes_and_input_errors() -> None:
    empty = np.zeros((0, 0), dtype=np.int64)
    for fn in (optimal, min_sum, brute_force):
        a = fn(empty)
        assert a.feasible and a.makespan == 0
    assert optimal(np.array([[7]])).makespan == 7
    assert optimal(np.array([[3.0, 1.0]])).makespan == 1  # integral floats are accepted
    with pytest.raises(ValueError, match="2-D"):
        optimal(np.arange(3))
    with pytest.raises(ValueError, match="more agents than goals"):
        optimal(np.zeros((3, 2), dtype=int))
    with pytest.raises(ValueError, match="integers"):
        optimal(np.array([[0.5, 1.0]]))
    with pytest.raises(ValueError, match=">= 0"):
        optimal(np.array([[-2, 1]]))
    with pytest.raises(ValueError, match="limited to k <= 8"):
        brute_force(np.zeros((9, 9), dtype=int))
    with pytest.raises(ValueError, match="unknown solver"):
        solve(np.zeros((1, 1), dtype=int), "nope")
    assert solve(np.array([[1, 2], [2, 1]]), "min-sum").sum_of_costs == 2
    assert optimal(np.array([[1, 2]])).as_dict() == {"1": "A"}
    assert optimal(np.array([[2, 1]])).as_dict(labels=False) == {"1": 1}


def _threshold_oracle(m: np.ndarray) -> int | None:
    """Smallest t whose finite entries <= t match every row (scipy's Hopcroft-Karp, linear scan)."""
    for t in np.unique(m[m != UNREACHABLE]):
        g = csr_matrix(((m != UNREACHABLE) & (m <= t)).astype(np.int8))
        if (maximum_bipartite_matching(g, perm_type="column") >= 0).all():
            return int(t)
    return None


@pytest.mark.parametrize("k", [9, 30, 64, 65, 120])
def test_bottleneck_against_threshold_scan(k: int) -> None:
    """Both matching kernels (small numba, large scipy) give the bottleneck of a linear scan."""
    rng = np.random.default_rng(k)
    for _ in range(8):
        m = rng.integers(0, int(rng.choice([3, 20, 500])), size=(k, k + int(rng.integers(0, 3))))
        m[rng.random(m.shape) < rng.choice([0.0, 0.5, 0.9])] = UNREACHABLE
        expect = _threshold_oracle(m)
        assert bottleneck_value(m) == expect
        a = optimal(m)
        assert a.makespan == expect and a.feasible == (expect is not None)


def test_large_k_2000() -> None:
    rng = np.random.default_rng(0)
    m = rng.integers(0, 400, size=(2000, 2000))
    a = optimal(m)
    assert a.feasible and len(set(a.goal_of.tolist())) == 2000
    t = a.makespan
    assert t is not None
    below = csr_matrix((m <= t - 1).astype(np.int8))
    assert (maximum_bipartite_matching(below, perm_type="column") < 0).any()  # t - 1 is not enough
    assert assignment_cost(m, a.goal_of)[0] == t


def test_matching_kernel_directly() -> None:
    def sat(rows: list[list[bool]]) -> bool:
        mask = np.array(rows, dtype=bool)
        return solvers._saturates_rows(mask, np.full(mask.shape[1], -1, dtype=np.int64))

    assert sat([[True] * 4] * 3)
    assert not sat([[True, False], [True, False]])
    assert sat([[True, True], [True, False]])  # needs an augmenting path: greedy gives row 0 column 0
    m = solvers._matching(np.array([[True, False, False], [True, False, False], [True, True, True]]))
    assert sorted(m.tolist()) == [-1, 0, 1] or sorted(m.tolist()) == [-1, 0, 2]


def test_tight_threshold_graph_is_fast() -> None:
    """A 2000x2000 world matrix whose bottleneck graph made scipy's Hopcroft-Karp take ~68 s."""
    import time

    rng = np.random.default_rng(3)
    # Sparse near-tight structure: each row sees ~20 random columns at small costs, the rest far.
    m = rng.integers(100, 400, size=(2000, 2000))
    for i in range(2000):
        m[i, rng.choice(2000, 20, replace=False)] = rng.integers(0, 25, size=20)
    t = time.perf_counter()
    a = optimal(m)
    assert a.feasible and time.perf_counter() - t < 30  # generous; ~0.5 s here
    assert a.makespan is not None and assignment_cost(m, a.goal_of)[0] == a.makespan
    below = solvers._matching(m <= a.makespan - 1)
    assert (below < 0).any()  # one less is not enough


def _tie_heavy(rng: np.random.Generator, max_k: int = 14) -> np.ndarray:
    k = int(rng.integers(1, max_k + 1))
    n = k + int(rng.integers(0, 4))
    m = rng.integers(0, int(rng.choice([1, 2, 3, 5, 10, 100])) + 1, size=(k, n))
    m[rng.random((k, n)) < rng.choice([0.0, 0.1, 0.4, 0.8])] = UNREACHABLE
    return m


def _plain_lsa(m: np.ndarray) -> list[int]:
    """The LSA uncompiled, as tiny matrices run it before numba is loaded."""
    out = np.empty(m.shape[0], dtype=np.int64)
    assert solvers._lsa_arrays(np.ascontiguousarray(m, dtype=np.int64), out)
    return out.tolist()


def test_python_lsa_is_scipys_assignment_ties_included() -> None:
    """The plain-Python LSA of tiny matrices returns exactly scipy's columns, not just an optimal sum."""
    rng = np.random.default_rng(12)
    ties = 0
    for _ in range(3000):
        m = np.abs(_tie_heavy(rng))
        assert _plain_lsa(m) == linear_sum_assignment(m)[1].tolist(), m
        ties += len(np.unique(m)) < m.size
    assert ties > 2000
    assert _plain_lsa(np.zeros((3, 3), dtype=np.int64)) == [0, 1, 2]  # scipy's identity


def test_compiled_lsa_is_scipys_assignment_ties_included() -> None:
    """The LSA the solvers use (scipy's algorithm compiled here, no scipy import) returns scipy's columns."""
    rng = np.random.default_rng(13)
    shapes = [(int(k), int(k) + int(rng.integers(0, 4))) for k in rng.integers(1, 15, size=1500)]
    shapes += [(k, k + d) for k in (50, 200, 600) for d in (0, 7)]
    for k, n in shapes:
        top = int(rng.choice([0, 1, 3, 10, 1000, 10**9]))
        m = rng.integers(0, top + 1, size=(k, n))
        assert solvers._lsa(m).tolist() == linear_sum_assignment(m)[1].tolist(), (k, n, top)
    assert solvers._lsa(np.zeros((300, 300), dtype=np.int64)).tolist() == list(range(300))


def test_tiny_path_equals_compiled_path(monkeypatch: pytest.MonkeyPatch) -> None:
    """optimal / min_sum / bottleneck_value give the same assignment with and without numba and scipy."""
    rng = np.random.default_rng(99)
    mats = [_tie_heavy(rng) for _ in range(1500)]
    mats += [Distances(sc).matrix for sc in generate(GeneratorSpec(), 200, seed=5).scenarios]
    assert all(m.size <= solvers.TINY_CELLS for m in mats)
    results = {}
    for tiny in (False, True):
        monkeypatch.setattr(solvers, "_tiny", lambda size, t=tiny: t)
        results[tiny] = [(fn(m).goal_of.tolist(), fn(m).makespan, fn(m).sum_of_costs, fn(m).feasible,
                          bottleneck_value(m)) for m in mats for fn in (optimal, min_sum)]
    assert results[True] == results[False]
    assert sum(not r[3] for r in results[True]) > 100  # infeasible matrices (partial matchings) too


def test_tiny_rule() -> None:
    import sys

    assert "numba" in sys.modules  # this test process loaded it (Distances): every matrix is compiled
    assert not solvers._tiny(4)


def test_narrow_matrices_give_the_same_assignments() -> None:
    """optimal / bottleneck_value keep an int8-int32 matrix in its type (no int64 copy): same answers."""
    rng = np.random.default_rng(21)
    for _ in range(300):
        m = _tie_heavy(rng, max_k=30)
        m[m > 127] = 127
        want = optimal(m)
        for dt in (np.int8, np.int16, np.int32, np.int64):
            got = optimal(m.astype(dt))
            assert got.goal_of.tolist() == want.goal_of.tolist() and got.makespan == want.makespan, dt
            assert got.sum_of_costs == want.sum_of_costs and bottleneck_value(m.astype(dt)) == want.makespan
    m = np.full((3, 3), 127, dtype=np.int8)  # (max + 1) must not wrap around in int8
    assert optimal(m).sum_of_costs == 381
