"""Collision-free execution: our plan checker, pymapf adapter, and `simulate --execution mapf`."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from click.testing import CliRunner

from goalassign import Scenario, StrategySpec, run_strategy, save_scenario
from goalassign.cli import cli
from goalassign.distance import Distances
from goalassign.generate import generate
from goalassign.mapf import MAX_PROBLEMS, check_plan, from_pymapf, plan_paths, to_pymapf


def corridor() -> Scenario:
    """Row 2 is a corridor with one side pocket at (3, 2); the agents must pass each other.

    Agent 1 starts at the left end and must reach (2, 3); agent 2 starts at the
    right end and must reach (2, 1): one of them has to step into the pocket.
    """
    walls = [[1, c] for c in range(5)] + [[3, c] for c in range(5) if c != 2] + [[4, c] for c in range(5)]
    walls += [[0, c] for c in range(5)]
    return Scenario.from_cells(5, [[2, 0], [2, 4]], [[2, 3], [2, 1]], walls)


def open_world() -> Scenario:
    return Scenario.from_cells(3, [[0, 0], [0, 2]], [[2, 0], [2, 2]], [[1, 1]])


# -- the checker ---------------------------------------------------------------------------

def test_checker_accepts_valid_plan() -> None:
    sc = open_world()
    paths = [[(0, 0), (1, 0), (2, 0)], [(0, 2), (1, 2), (2, 2)]]
    assert check_plan(sc, [0, 1], paths) == []
    # shorter path = waits on its last cell; goals may be given as cells
    assert check_plan(sc, [(2, 0), (2, 2)], [[(0, 0), (1, 0), (2, 0)], [(0, 2), (0, 2), (1, 2), (2, 2)]]) == []


def test_checker_rejects_vertex_conflict() -> None:
    sc = Scenario.from_cells(3, [[0, 0], [0, 2]], [[1, 1], [2, 1]])
    paths = [[(0, 0), (0, 1), (1, 1)], [(0, 2), (0, 1), (1, 1), (2, 1)]]
    problems = check_plan(sc, [0, 1], paths)
    assert any("vertex conflict" in p and "t=1" in p for p in problems)


def test_checker_rejects_vertex_conflict_with_parked_agent() -> None:
    sc = Scenario.from_cells(3, [[0, 0], [2, 2]], [[0, 1], [0, 2]])
    # agent 1 parks on (0,1) at t=1; agent 2 walks through it at t=3
    paths = [[(0, 0), (0, 1)], [(2, 2), (2, 1), (1, 1), (0, 1), (0, 2)]]
    assert any("vertex conflict" in p for p in check_plan(sc, [0, 1], paths))


def test_checker_rejects_swap() -> None:
    sc = Scenario.from_cells(4, [[0, 0], [0, 1]], [[0, 3], [3, 0]])
    paths = [[(0, 0), (0, 1), (0, 2), (0, 3)], [(0, 1), (0, 0), (1, 0), (2, 0), (3, 0)]]
    problems = check_plan(sc, [0, 1], paths)
    assert len(problems) == 1 and "swap conflict" in problems[0] and "t=0 and t=1" in problems[0]


def test_checker_rejects_jump_obstacle_offgrid_start_and_end() -> None:
    sc = open_world()
    assert any("jumps" in p for p in check_plan(sc, [0, 1], [[(0, 0), (2, 0)], [(0, 2), (1, 2), (2, 2)]]))
    assert any("diagonal" in p or "jumps" in p
               for p in check_plan(sc, [0, 1], [[(0, 0), (1, 0), (2, 0)], [(0, 2), (1, 1), (2, 2)]]))
    assert any("obstacle" in p for p in check_plan(sc, [0, 1], [[(0, 0), (1, 0), (2, 0)], [(0, 2), (0, 1), (1, 1), (2, 1), (2, 2)]]))
    assert any("outside" in p for p in check_plan(sc, [0, 1], [[(0, 0), (-1, 0), (0, 0), (1, 0), (2, 0)], [(0, 2), (1, 2), (2, 2)]]))
    assert any("starts at" in p for p in check_plan(sc, [0, 1], [[(1, 0), (2, 0)], [(0, 2), (1, 2), (2, 2)]]))
    wrong_end = check_plan(sc, [0, 1], [[(0, 0), (1, 0)], [(0, 2), (1, 2), (2, 2)]])
    assert any("ends at [1, 0], not on its goal [2, 0]" in p for p in wrong_end)
    # the goals are the assigned ones, not file order
    assert check_plan(sc, [1, 0], [[(0, 0), (1, 0), (2, 0)], [(0, 2), (1, 2), (2, 2)]]) != []
    assert "paths for 2 agents" in check_plan(sc, [0, 1], [[(0, 0)]])[0]
    assert "empty" in check_plan(sc, [0, 1], [[], [(0, 2)]])[0]


def test_checker_lists_vertex_then_swap_conflicts_up_to_the_cap() -> None:
    # Columns 0-5: agents on rows 0 and 1 trade cells every step for 12 steps (66 swaps);
    # agents 13-16 meet two by two on (4, 0) and (4, 1) and stay there (22 vertex conflicts).
    sc = Scenario.from_cells(6, [[r, c] for r in (0, 1) for c in range(6)] + [[3, 0], [3, 1], [5, 0], [5, 1]],
                             [[2, c] for c in range(6)] + [[4, c] for c in range(2, 6)]
                             + [[5, c] for c in range(2, 6)] + [[3, 4], [3, 5]])
    paths = ([[(0, c), (1, c)] * 6 for c in range(6)] + [[(1, c), (0, c)] * 6 for c in range(6)]
             + [[(3, 0), (4, 0)], [(3, 1), (4, 1)], [(5, 0), (4, 0)], [(5, 1), (4, 1)]])
    problems = check_plan(sc, [p[-1] for p in paths], paths)
    assert len(problems) == MAX_PROBLEMS
    vertex = [p for p in problems if p.endswith("(vertex conflict)")]
    assert len(vertex) == 22 and problems[:22] == vertex  # every vertex conflict, before the swaps
    assert problems[0] == "agents 13 and 15 are both at [4, 0] at t=1 (vertex conflict)"
    assert problems[22] == "agents 1 and 7 swap [0, 0] <-> [1, 0] between t=0 and t=1 (swap conflict)"
    assert all(p.endswith("(swap conflict)") for p in problems[22:])
    # a path broken on its own hides the conflicts: only its own problems are listed
    paths[0] = [(0, 0), (2, 0), (1, 0)]
    assert check_plan(sc, [p[-1] for p in paths], paths) == [
        "agent 1 jumps from [0, 0] to [2, 0] between t=0 and t=1"]


def test_coordinate_conversion_roundtrip() -> None:
    assert to_pymapf((0, 3), 10) == (9, 3)
    for cell in [(0, 0), (9, 9), (3, 7)]:
        assert from_pymapf(to_pymapf(cell, 10), 10) == cell


# -- the adapter ---------------------------------------------------------------------------

@pytest.mark.parametrize("solver", ["lacam", "pibt", "cbs"])
def test_corridor_plans_are_valid(solver: str) -> None:
    sc = corridor()
    plan = plan_paths(sc, [0, 1], solver=solver)
    assert not plan.failed, plan.error
    assert check_plan(sc, [0, 1], plan.paths) == []
    assert all(len(p) == plan.makespan + 1 for p in plan.paths)
    # straight-line distances are 3 each; the agents must detour through the pocket
    assert plan.makespan > 3 and plan.sum_of_costs is not None and plan.sum_of_costs > 6
    assert plan.sum_of_costs == sum(a for a in plan.arrivals if a is not None)
    if solver == "cbs":
        assert plan.sum_of_costs == 9  # optimal: one agent waits in the pocket


def test_prioritized_fails_cleanly_on_corridor() -> None:
    plan = plan_paths(corridor(), [0, 1], solver="prioritized")
    assert plan.failed and plan.error and "prioritized" in plan.error
    assert plan.arrivals == [None, None] and plan.sum_of_costs is None


def test_failures_are_recorded() -> None:
    sc = corridor()
    assert "no target" in (plan_paths(sc, [0, -1]).error or "")
    assert "share" in (plan_paths(sc, [0, 0]).error or "")
    long = plan_paths(sc, [0, 1], solver="cbs", max_steps=3)
    assert long.failed and "max_steps" in (long.error or "")
    blocked = Scenario.from_cells(3, [[0, 0], [2, 2]], [[0, 2], [2, 0]], [[1, 0], [1, 1], [1, 2]])
    assert "cannot reach goal B" in (plan_paths(blocked, [1, 0]).error or "")
    with pytest.raises(ValueError):
        plan_paths(sc, [0, 1], solver="astar")


def test_invalid_solver_plan_is_an_error(monkeypatch: pytest.MonkeyPatch) -> None:
    import pymapf

    class Liar:
        def solve(self, problem: Any, observer: Any = None) -> Any:
            # both agents teleport straight to their goals, through the walls
            return pymapf.Solution({a.name: [a.start, a.goal] for a in problem.agents}, "liar", 1)

    monkeypatch.setattr(pymapf, "get_solver", lambda name, **kw: Liar())
    plan = plan_paths(corridor(), [0, 1])
    assert plan.failed and plan.error and plan.error.startswith("invalid plan from lacam: agent 1 jumps")
    assert plan.problems


def test_solver_giving_nothing_is_an_error(monkeypatch: pytest.MonkeyPatch) -> None:
    import pymapf

    class Nothing:
        def solve(self, problem: Any, observer: Any = None) -> Any:
            return None

    monkeypatch.setattr(pymapf, "get_solver", lambda name, **kw: Nothing())
    plan = plan_paths(corridor(), [0, 1], solver="pibt")
    assert plan.failed and "pibt found no plan" in (plan.error or "")


def test_prioritized_time_limit() -> None:
    sc = generate("paper-large", count=1, seed=0).scenarios[0]
    plan = plan_paths(sc, list(range(sc.k)), solver="prioritized", time_limit=0.0)
    assert plan.failed and "within 0 s" in (plan.error or "")


def test_fast_distance_oracle_restored() -> None:
    import pymapf.algorithms.lacam as lacam_mod
    import pymapf.algorithms.pibt as pibt_mod

    before = pibt_mod._DistanceOracle
    plan_paths(corridor(), [0, 1])
    assert pibt_mod._DistanceOracle is before and lacam_mod._DistanceOracle is before


def test_fast_distances_answer_from_our_fields_for_their_goals_only() -> None:
    import pymapf
    import pymapf.algorithms.lacam as lacam_mod
    import pymapf.algorithms.pibt as pibt_mod

    from goalassign.mapf import _fast_distances

    sc = corridor()
    d = Distances(sc)
    n = sc.size
    goals = {"a1": to_pymapf(sc.goals[0], n), "a2": to_pymapf(sc.goals[1], n)}
    fields = {"a1": d.fields[0][::-1, :], "a2": d.fields[1][::-1, :]}
    grid = pymapf.GridMap(sc.obstacles[::-1, :])
    own = pibt_mod._DistanceOracle(grid, goals)
    with _fast_distances(fields, goals):
        ours = lacam_mod._DistanceOracle(grid, goals)  # what LaCAM and PIBT now build
        other = pibt_mod._DistanceOracle(grid, {"a1": goals["a2"], "a2": goals["a1"]})
    assert type(ours).__name__ == "_FieldOracle" and type(other) is type(own)
    for name in goals:
        for r in range(n):
            for c in range(n):
                cell = to_pymapf((r, c), n)
                assert ours(name, cell) == own(name, cell) and ours.reachable(name, cell) == own.reachable(name, cell)
    assert ours("a1", to_pymapf(sc.agents[0], n)) == 3.0


# -- through the simulator and the CLI -----------------------------------------------------

@pytest.mark.parametrize("policy", ["optimal", "greedy", "auction"])
def test_mapf_execution_on_generated_worlds(policy: str) -> None:
    for sc in generate("paper-large", count=4, seed=5).scenarios:
        d = Distances(sc)
        res = run_strategy(sc, StrategySpec(policy=policy, execution="mapf"), distances=d)
        assert not res.failed, res.error
        assert check_plan(sc, res.initial_targets, res.paths) == []
        assert res.static_makespan is not None and res.makespan >= res.static_makespan
        assert res.stats["mapf_expanded"] >= 0


def test_mapf_execution_on_warehouse_corridors() -> None:
    sc = generate("warehouse-64", count=1, seed=2).scenarios[0]
    res = run_strategy(sc, StrategySpec(policy="optimal", execution="mapf", max_steps=500))
    assert not res.failed, res.error
    assert check_plan(sc, res.initial_targets, res.paths) == []


def test_mapf_failure_goes_into_the_result() -> None:
    res = run_strategy(open_world(), StrategySpec(policy="optimal", execution="mapf", max_steps=1))
    assert res.failed and res.error and "max_steps" in res.error and res.makespan == 1
    assert res.sum_of_costs is None and res.arrivals == [None, None]
    assert res.to_json()["error"] == res.error


def test_simulate_mapf_json(tmp_path: Path) -> None:
    f = save_scenario(corridor(), tmp_path / "corridor.yaml")
    out = CliRunner().invoke(cli, ["simulate", str(f), "--strategy", "optimal", "--execution", "mapf", "--json"])
    assert out.exit_code == 0, out.output
    rec = json.loads(out.output.strip().splitlines()[-1])
    assert rec["failed"] is False and rec["execution"] == "mapf"
    paths = rec["paths"]
    assert set(paths) == {"1", "2"}
    assert all(len(p) == rec["makespan"] + 1 for p in paths.values())
    assert paths["1"][0] == [2, 0] and paths["2"][0] == [2, 4]
    goals = {"A": [2, 3], "B": [2, 1]}
    assert all(paths[a][-1] == goals[g] for a, g in rec["assignment"].items())
    assert rec["sum_of_costs"] == sum(rec["arrivals"].values())
    sc = corridor()
    cells = [[tuple(c) for c in paths[str(i + 1)]] for i in range(2)]
    assert check_plan(sc, [(2, 3), (2, 1)] if rec["assignment"]["1"] == "A" else [(2, 1), (2, 3)], cells) == []
    assert np.array_equal(sc.agents, np.array([[2, 0], [2, 4]]))
