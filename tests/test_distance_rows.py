"""Distances without full fields (goal_rows) and the narrow field dtype (field_dtype): same values."""

from __future__ import annotations

import numpy as np

from goalassign.distance import (
    UNREACHABLE,
    Distances,
    agent_goal_matrix,
    distance_fields,
    field_dtype,
    goal_rows,
)
from goalassign.generate import GeneratorSpec, generate


def test_goal_rows_equal_the_matrix_of_the_fields() -> None:
    rng = np.random.default_rng(3)
    for _ in range(200):
        n = int(rng.integers(1, 24))
        obstacles = rng.random((n, n)) < rng.uniform(0, 0.6)
        cells = rng.permutation(n * n)
        k = int(rng.integers(1, max(2, n * n // 2)))
        agents = np.stack(np.divmod(cells[:k], n), axis=1)
        goals = rng.integers(0, n, size=(int(rng.integers(1, 90)), 2))  # goals may sit on obstacles
        rows = goal_rows(obstacles, goals, agents)
        full = agent_goal_matrix(distance_fields(obstacles, goals), agents)
        assert rows.dtype == np.int32 and rows.shape == (k, len(goals))
        assert np.array_equal(rows, full)
        limit = int(rng.integers(0, 2 * n))  # BFS stopped at that depth: farther pairs are unreachable
        assert np.array_equal(goal_rows(obstacles, goals, agents, limit), np.where(full > limit, UNREACHABLE, full))
    # Two agents on one cell (not a valid scenario, but the function is plain arrays): still equal.
    obstacles = np.zeros((5, 5), dtype=bool)
    agents = np.array([[0, 0], [0, 0], [4, 4]])
    goals = np.array([[2, 2], [4, 0]])
    assert np.array_equal(goal_rows(obstacles, goals, agents),
                          agent_goal_matrix(distance_fields(obstacles, goals), agents))


def test_goal_rows_of_generated_worlds_with_unreachable_pairs() -> None:
    spec = GeneratorSpec(size=40, agents=(60, 120), obstacles=None, density=0.35, require_reachable=False)
    for sc in generate(spec, 6, seed=1).scenarios:
        d = Distances(sc)
        rows = goal_rows(sc.obstacles, sc.goals, sc.agents)
        assert np.array_equal(rows, d.matrix) and (rows == UNREACHABLE).any()


def test_field_dtype_holds_every_distance() -> None:
    rng = np.random.default_rng(8)
    for _ in range(150):
        n = int(rng.integers(2, 40))
        obstacles = rng.random((n, n)) < rng.uniform(0, 0.6)
        free = np.argwhere(~obstacles)
        if not len(free):
            continue
        exact = distance_fields(obstacles, free)
        dt = field_dtype(obstacles)
        assert exact.max() <= np.iinfo(dt).max
        assert np.array_equal(distance_fields(obstacles, free, dt), exact)
    # A serpentine corridor: the distances approach the number of free cells.
    n = 41
    obstacles = np.zeros((n, n), dtype=bool)
    for r in range(1, n, 2):
        obstacles[r, :] = True
        obstacles[r, (n - 1) if (r // 2) % 2 == 0 else 0] = False
    far = distance_fields(obstacles, np.array([[0, 0]])).max()
    assert far > 127 and field_dtype(obstacles) == np.int16
    d = Distances(generate("paper", 1, seed=0).scenarios[0])
    assert d.fields.dtype == np.int8 and d.matrix.dtype == np.int32
