"""`goalassign solve --solver optimal` searches a BFS depth limit; the assignment is optimal()'s, exactly."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from goalassign.cli import cli
from goalassign.cli.core import optimal_by_threshold
from goalassign.distance import Distances, bottleneck_lower_bound
from goalassign.generate import GeneratorSpec, generate
from goalassign.solvers import optimal
from goalassign.world import Scenario, save_scenario


def _same(sc: Scenario) -> None:
    full = optimal(Distances(sc).matrix)
    fast = optimal_by_threshold(sc)
    assert (fast.feasible, fast.makespan, fast.sum_of_costs) == (full.feasible, full.makespan, full.sum_of_costs)
    if full.feasible:
        assert np.array_equal(fast.goal_of, full.goal_of), sc.to_dict()
        lb = bottleneck_lower_bound(sc.obstacles, sc.goals, sc.agents)
        assert lb is not None and full.makespan is not None and lb <= full.makespan


def test_paper_and_dense_worlds() -> None:
    for preset, n in (("paper", 1500), ("dense", 200), ("paper-large", 100), ("warehouse-64", 10)):
        for sc in generate(preset, n, seed=21).scenarios:
            _same(sc)


def test_worlds_with_walled_off_cells_and_many_agents() -> None:
    spec = GeneratorSpec(size=24, agents=(5, 120), obstacles=None, density=0.3, require_reachable=False)
    for sc in generate(spec, 80, seed=4).scenarios:
        _same(sc)
    for sc in generate(GeneratorSpec(size=96, agents=(400, 400), obstacles=None, density=0.2), 1, seed=0).scenarios:
        _same(sc)


def test_cli_solve_json(tmp_path: Path) -> None:
    worlds = generate("paper", 20, seed=2).scenarios
    files = [str(save_scenario(sc, tmp_path / f"{sc.name}.json")) for sc in worlds]
    res = CliRunner().invoke(cli, ["solve", *files, "--json"])
    assert res.exit_code == 0, res.output
    for line, sc in zip(res.output.strip().splitlines(), worlds, strict=True):
        rec = json.loads(line)
        want = optimal(Distances(sc).matrix)
        assert rec["assignment"] == want.as_dict() and rec["makespan"] == want.makespan
        assert rec["sum_of_costs"] == want.sum_of_costs and rec["feasible"] == want.feasible


def test_numpy_bfs_of_small_worlds_equals_the_kernels(monkeypatch: pytest.MonkeyPatch) -> None:
    """Small worlds' goal rows and lower bound come from numpy BFS before numba loads: same numbers."""
    import goalassign.distance as gd

    specs = [GeneratorSpec(), GeneratorSpec(size=6, agents=(1, 8), obstacles=(4, 14), require_reachable=False),
             GeneratorSpec(size=12, agents=(1, 10), obstacles=(10, 70), require_reachable=False)]
    worlds = [sc for i, spec in enumerate(specs) for sc in generate(spec, 150, seed=30 + i).scenarios]
    arrays = [(sc.obstacles, sc.goals, sc.agents) for sc in worlds]
    wall = np.zeros((5, 5), dtype=bool)
    wall[2, 2] = True
    arrays.append((wall, np.array([[4, 4], [2, 2]]), np.array([[0, 0], [0, 0]])))  # agents share a cell, goal on a wall
    got = {}
    for tiny in (False, True):
        monkeypatch.setattr(gd, "_tiny", lambda work, cells, t=tiny: t)
        got[tiny] = [(gd.goal_rows(*arr, limit=lim).tolist(), gd.bottleneck_lower_bound(*arr))
                     for arr in arrays for lim in (None, 2, 7)]
        assert np.array_equal(gd._fields_numpy(worlds[0].obstacles, worlds[0].goals),
                              gd.distance_fields(worlds[0].obstacles, worlds[0].goals))
    assert got[True] == got[False]
    assert any(lb is None for _, lb in got[True])
