"""The benchmark's synthetic sortation warehouse (benchmarks/bench_lifelong.py, big_problem): seeded, at least
2 million free cells at 1,600 x 1,600, every robot and station on one component; a small one runs conflict-free."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import numpy as np

from goalassign.distance import distance_fields
from goalassign.lifelong import LifelongOptions, LifelongRun

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))


def _problem(side: int, robots: int, seed: int = 0) -> Any:
    from bench_lifelong import big_problem

    return big_problem(side, robots, seed)


def test_the_big_map_is_seeded_large_and_connected() -> None:
    sc, tasks, n_free = _problem(1600, 10_000)
    assert n_free == int((~sc.obstacles).sum()) >= 2_000_000 and sc.k == 10_000
    assert tasks.pool == 15_000 and tasks.count == 25_000 and (np.diff(tasks.offsets) == 2).all()
    assert len(np.unique(sc.agents, axis=0)) == sc.k and not sc.obstacles[sc.agents[:, 0], sc.agents[:, 1]].any()
    stations = np.unique(tasks.cells, axis=0)
    assert len(stations) == 256 and not sc.obstacles[stations[:, 0], stations[:, 1]].any()
    field = distance_fields(sc.obstacles, stations[:1], np.int16)[0]  # one BFS: everything reachable from a station
    assert (field[~sc.obstacles] >= 0).all()
    again, tasks2, _ = _problem(1600, 10_000)
    assert np.array_equal(again.agents, sc.agents) and tasks2 == tasks
    other, _, _ = _problem(1600, 10_000, seed=1)
    assert not np.array_equal(other.obstacles, sc.obstacles)


def test_a_small_sortation_problem_runs_without_conflict() -> None:
    sc, tasks, _ = _problem(200, 600)
    run = LifelongRun(sc, LifelongOptions(horizon=60, scheduler="lorr-greedy"), tasks)
    for _ in range(60):
        before = run.pos.copy()
        run.step()
        assert len(np.unique(run.pos)) == run.pos.size  # no two robots on one cell
        moved = run.pos != before
        assert (run.nbr[before[moved]] == run.pos[moved, None]).any(axis=1).all()  # moves to a neighbour
    st = run.stats()
    assert st.conflicts == 0 and st.tasks_finished > 0 and st.agents == 600
