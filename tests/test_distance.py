"""BFS distance fields, the agent-goal matrix and the UNREACHABLE marker."""

from __future__ import annotations

from collections import deque

import numpy as np
import pytest

from goalassign.distance import (
    UNREACHABLE,
    Distances,
    agent_goal_matrix,
    as_cost,
    distance_field,
    distance_fields,
)
from goalassign.generate import GeneratorSpec, generate
from goalassign.solvers import optimal
from goalassign.world import Scenario


def _bfs(obstacles: np.ndarray, src: tuple[int, int]) -> np.ndarray:
    n_r, n_c = obstacles.shape
    out = np.full(obstacles.shape, UNREACHABLE, dtype=np.int64)
    if obstacles[src]:
        return out
    out[src] = 0
    queue = deque([src])
    while queue:
        r, c = queue.popleft()
        for dr, dc in ((1, 0), (-1, 0), (0, -1), (0, 1)):
            rr, cc = r + dr, c + dc
            if 0 <= rr < n_r and 0 <= cc < n_c and not obstacles[rr, cc] and out[rr, cc] < 0:
                out[rr, cc] = out[r, c] + 1
                queue.append((rr, cc))
    return out


def test_fields_match_plain_bfs() -> None:
    rng = np.random.default_rng(0)
    for _ in range(60):
        n = int(rng.integers(1, 14))
        obstacles = rng.random((n, n)) < rng.uniform(0, 0.5)
        sources = rng.integers(0, n, size=(int(rng.integers(1, 6)), 2))
        fields = distance_fields(obstacles, sources)
        assert fields.dtype == np.int32 and fields.shape == (len(sources), n, n)
        for s, (r, c) in enumerate(sources):
            assert np.array_equal(fields[s], _bfs(obstacles, (int(r), int(c))))


def test_unreachable_marker() -> None:
    obstacles = np.zeros((4, 4), dtype=bool)
    obstacles[0, 1] = obstacles[1, 0] = True  # (0, 0) is walled off
    f = distance_field(obstacles, (3, 3))
    assert f[0, 0] == UNREACHABLE and f[0, 1] == UNREACHABLE and f[3, 3] == 0 and f[1, 1] == 4
    assert (distance_field(obstacles, (0, 1)) == UNREACHABLE).all()  # source on an obstacle
    assert not np.isinf(f.astype(float)).any()
    assert distance_fields(obstacles, np.zeros((0, 2))).shape == (0, 4, 4)


def test_matrix_and_distances() -> None:
    sc = Scenario.from_cells(4, [[0, 0], [3, 3]], [[3, 0], [0, 3]], [[1, 0], [0, 1]])
    d = Distances(sc)
    assert d.matrix.tolist() == [[UNREACHABLE, UNREACHABLE], [3, 3]]
    assert not d.feasible and d.optimal_makespan is None
    assert d.at(0, (3, 3)) == 3 and d.row((3, 3)).tolist() == [3, 3]
    assert np.array_equal(agent_goal_matrix(d.fields, sc.agents), d.matrix)


def test_optimal_makespan_cached_equals_solver() -> None:
    spec = GeneratorSpec(size=8, agents=(2, 5), obstacles=(5, 20), require_reachable=False)
    for sc in generate(spec, 40, seed=1).scenarios:
        d = Distances(sc)
        assert d.optimal_makespan == optimal(d.matrix).makespan
        assert d.optimal_makespan is d.optimal_makespan or d.optimal_makespan is None


def test_as_cost() -> None:
    m = np.array([[1, UNREACHABLE], [2, 3]])
    c = as_cost(m)
    assert c[0, 0] == 1 and c[1, 1] == 3 and c[0, 1] > 1 + 2 + 3
    assert as_cost(m, big=99)[0, 1] == 99
    assert as_cost(np.full((2, 2), UNREACHABLE)).min() > 0


@pytest.mark.parametrize("n", [1, 2, 64])
def test_grid_sizes(n: int) -> None:
    f = distance_field(np.zeros((n, n), dtype=bool), (0, 0))
    assert f[n - 1, n - 1] == 2 * (n - 1)


def test_many_sources_threaded_equal_plain() -> None:
    rng = np.random.default_rng(5)
    obstacles = rng.random((30, 30)) < 0.25
    sources = rng.integers(0, 30, size=(150, 2))  # enough for the multi-thread path
    fields = distance_fields(obstacles, sources)
    for s in range(0, 150, 7):
        r, c = sources[s]
        assert np.array_equal(fields[s], _bfs(obstacles, (int(r), int(c))))
