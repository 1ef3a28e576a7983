"""The lifelong ``optimal`` scheduler's solver (solvers.optimal_sparse): the bottleneck of solvers.optimal,
the least sum among assignments that reach it, on random small matrices (ties, zeros, unreachable pairs)."""

from __future__ import annotations

import numpy as np
import pytest

from goalassign.solvers import UNREACHABLE, assignment_cost, brute_force, optimal, optimal_sparse


@pytest.mark.parametrize("dtype", [np.int16, np.int64])
def test_optimal_sparse_matches_optimal_on_random_matrices(dtype: type) -> None:
    rng = np.random.default_rng(7)
    feasible = 0
    for _ in range(400):
        a = int(rng.integers(1, 8))
        o = int(rng.integers(a, 10))
        top = int(rng.choice([3, 10, 60]))  # few distinct values: many ties
        m = rng.integers(0, top, size=(a, o))
        m[rng.random((a, o)) < rng.choice([0.0, 0.2, 0.5])] = UNREACHABLE
        m = m.astype(dtype)
        ref, got = optimal(m), optimal_sparse(m)
        assert got.feasible == ref.feasible
        if not ref.feasible:
            assert got.makespan is None and (got.goal_of >= 0).sum() == (ref.goal_of >= 0).sum()
            continue
        feasible += 1
        assert (got.makespan, got.sum_of_costs) == (ref.makespan, ref.sum_of_costs)
        assert assignment_cost(m, got.goal_of) == (got.makespan, got.sum_of_costs)
        assert len(set(got.goal_of.tolist())) == a  # one goal per agent
        if o <= 8 and a == o:
            bf = brute_force(m)
            assert (got.makespan, got.sum_of_costs) == (bf.makespan, bf.sum_of_costs)
    assert feasible > 200


def test_optimal_sparse_prefers_the_least_sum_at_the_bottleneck() -> None:
    got = optimal_sparse(np.array([[0, 5], [5, 9]]))  # min-sum would take 0 + 9; the bottleneck is 5
    assert (got.makespan, got.sum_of_costs, got.goal_of.tolist()) == (5, 10, [1, 0])
    got = optimal_sparse(np.array([[2, 2, 0], [2, 2, 2]]))  # bottleneck 2 either way; the least sum is 0 + 2
    assert (got.makespan, got.sum_of_costs, int(got.goal_of[0])) == (2, 2, 2)
    assert optimal_sparse(np.zeros((0, 3), dtype=np.int64)).feasible
