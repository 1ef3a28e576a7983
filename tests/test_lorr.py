"""LoRR problems: locations, the four example problems, the task list in meta, round trips, bad files, convert."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from clihelp import run_main
from goalassign.lorr import is_lorr_problem, load_lorr, read_problem, to_cell, to_location
from goalassign.tasks import META_KEY, TaskSet, task_set, with_tasks
from goalassign.world import Scenario, ScenarioError, load_scenario, save_scenario

DATA = Path(__file__).parent / "data" / "lorr"
WAREHOUSE = Path(__file__).parents[1] / "benchmarks" / "data" / "lorr" / "warehouse.domain" / "fulfill-example_2500.json"
PROBLEMS = {
    "maze": (DATA / "maze.domain" / "maze-example_40.json", 40, 160, 60),
    "random": (DATA / "random.domain" / "random-example_400.json", 400, 3200, 600),
    "room": (DATA / "room.domain" / "room-example_150.json", 150, 1375, 225),
}


def _numbers(path: Path) -> list[str]:
    lines = [ln.strip() for ln in path.read_text().splitlines() if ln.strip()]
    return lines[1:] if lines[0].startswith("#") else lines


def _raw_map(path: Path) -> list[str]:
    lines = path.read_text().splitlines()
    return lines[4:]


def test_location_round_trip_on_a_non_square_map() -> None:
    h, w = 140, 500
    locs = np.arange(h * w)
    cells = [to_cell(int(x), h, w) for x in locs]
    assert all(0 <= r < h and 0 <= c < w for r, c in cells)
    assert [to_location(r, c, h, w) for r, c in cells] == locs.tolist()
    assert len(set(cells)) == h * w
    assert to_cell(0, h, w) == (h - 1, 0)  # location 0 is the top-left: our top row
    assert to_cell(h * w - 1, h, w) == (0, w - 1)  # the last is the bottom-right: our row 0
    assert to_cell(w + 3, h, w) == (h - 2, 3)


@pytest.mark.parametrize("name", sorted(PROBLEMS))
def test_example_problems_load(name: str) -> None:
    path, team, n_tasks, pool = PROBLEMS[name]
    sc = load_lorr(path)
    ts = task_set(sc)
    assert ts is not None
    assert (sc.k, ts.count, ts.pool) == (team, n_tasks, pool)
    problem = read_problem(path)
    lines = _raw_map(problem.map_file)
    h, w = len(lines), len(lines[0])
    assert sc.size == max(h, w) and sc.meta["map_height"] == h and sc.meta["map_width"] == w
    # Every map character lands on its cell: '@'/'T' obstacles, everything else free.
    for lrow, text in enumerate(lines):
        for col, ch in enumerate(text):
            assert sc.obstacles[h - 1 - lrow, col] == (ch in "@T")
    starts = [int(x) for x in _numbers(problem.agent_file)[1:]]
    assert sc.agents.tolist() == [list(to_cell(x, h, w)) for x in starts[:team]]
    tasks = [[int(x) for x in ln.split(",")] for ln in _numbers(problem.task_file)[1:]]
    assert ts.tasks() == [[to_cell(x, h, w) for x in t] for t in tasks]
    assert [[to_location(r, c, h, w) for r, c in t] for t in ts.tasks()] == tasks
    # The one-shot goals are free, distinct, apart from the starts, and errands of the tasks.
    errand_cells = set(map(tuple, ts.cells.tolist()))
    goals = set(map(tuple, sc.goals.tolist()))
    assert len(goals) == team and not goals & set(map(tuple, sc.agents.tolist())) and goals <= errand_cells
    assert not sc.obstacles[sc.goals[:, 0], sc.goals[:, 1]].any()


def test_room_uses_the_first_team_size_agents_and_a_smaller_team() -> None:
    path = PROBLEMS["room"][0]
    assert len(_numbers(read_problem(path).agent_file)) == 251  # count + 250 agents, team 150
    full = load_lorr(path)
    small = load_lorr(path, team_size=20)
    assert small.k == 20 and np.array_equal(small.agents, full.agents[:20])
    ts = task_set(small)
    assert ts is not None and ts.pool == 30  # floor(1.5 * 20)


def test_notes_name_the_rules_not_modelled() -> None:
    ts = task_set(load_lorr(PROBLEMS["maze"][0]))
    assert ts is not None and "\n" not in ts.notes
    for key in ("agentCounter=3", "agentSize=1.0", "delayConfig", "pDelay=0.0003"):
        assert key in ts.notes


@pytest.mark.parametrize("suffix", [".yaml", ".json"])
def test_save_and_load_round_trip(tmp_path: Path, suffix: str) -> None:
    sc = load_lorr(PROBLEMS["random"][0])
    out = save_scenario(sc, tmp_path / f"random{suffix}", compact=True)
    text = out.read_text()
    assert "obstacle_mask" in text and "obstacles" not in text.replace("obstacle_mask", "")
    back = load_scenario(out)
    assert back == sc
    assert task_set(back, out) == task_set(sc)
    assert back.meta == sc.meta


def test_warehouse_is_padded_to_a_square() -> None:
    sc = load_lorr(WAREHOUSE)
    ts = task_set(sc)
    assert ts is not None
    assert (sc.size, sc.k, ts.count, ts.pool) == (500, 2500, 22500, 3750)
    assert sc.obstacles[140:].all()  # the 360 rows above the 140-row map are walls
    assert not sc.obstacles[:140].all(axis=1).any()
    assert set(np.diff(ts.offsets).tolist()) <= {2, 3}


def test_convert_cli_writes_the_problem(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "maze.yaml"
    code, _, err = run_main(["convert", str(PROBLEMS["maze"][0]), "--out", str(out)], capsys)
    assert code == 0, err
    assert "40 agents, 160 tasks, pool 60" in err and "not modelled: agentCounter=3" in err
    back = load_scenario(out)
    assert back == load_lorr(PROBLEMS["maze"][0])
    assert "obstacle_mask" in out.read_text()
    code, _, err = run_main(["convert", str(PROBLEMS["room"][0]), "--agents", "7", "--out", str(out)], capsys)
    assert code == 0 and load_scenario(out).k == 7
    assert is_lorr_problem(PROBLEMS["room"][0]) and not is_lorr_problem(out)


def _copy(tmp_path: Path, name: str = "maze") -> Path:
    src = PROBLEMS[name][0].parent
    dst = tmp_path / src.name
    shutil.copytree(src, dst)
    for p in dst.rglob("*"):
        p.chmod(0o644 if p.is_file() else 0o755)
    return dst / PROBLEMS[name][0].name


def _edit_json(problem: Path, **changes: object) -> None:
    data = json.loads(problem.read_text())
    for k, v in changes.items():
        if v is None:
            data.pop(k)
        else:
            data[k] = v
    problem.write_text(json.dumps(data))


def _edit_line(path: Path, index: int, text: str) -> None:
    lines = path.read_text().splitlines()
    lines[index] = text
    path.write_text("\n".join(lines) + "\n")


BAD_CASES = {
    "no team size": (lambda p: _edit_json(p, teamSize=None), "json", "'teamSize' must be an integer"),
    "team too big": (lambda p: _edit_json(p, teamSize=41), "agents", "the team has 41 agents but the file lists 40"),
    "bad reveal": (lambda p: _edit_json(p, numTasksReveal="many"), "json", "'numTasksReveal' must be a number"),
    "no reveal": (lambda p: _edit_json(p, numTasksReveal=0.01), "json", "reveals no task"),
    "missing map": (lambda p: _edit_json(p, mapFile="maps/none.map"), "none.map", "no such file"),
    "agent off the map": (lambda p: _edit_line(p.parent / "agents/maze-example_40.agents", 2, "1024"), "agents",
                          "line 3: location 1024 is outside the map (0..1023)"),
    "agent on a wall": (lambda p: _edit_line(p.parent / "agents/maze-example_40.agents", 2, "0"), "agents",
                        "line 3: location 0 is an obstacle of the map"),
    "two agents on a cell": (lambda p: _edit_line(p.parent / "agents/maze-example_40.agents", 3, "1005"), "agents",
                             "location 1005 is also the start on line 3"),
    "short task file": (lambda p: _edit_line(p.parent / "tasks/maze-example_40.tasks", 1, "161"), "tasks",
                        "the count says 161, the file has 160 entries"),
    "bad errand": (lambda p: _edit_line(p.parent / "tasks/maze-example_40.tasks", 5, "203,x"), "tasks",
                   "line 6: expected comma-separated locations"),
    "map character": (lambda p: _edit_line(p.parent / "maps/maze-32-32-2.map", 4, "?" * 32), "maze-32-32-2.map",
                      "unknown map character '?'"),
    "not a problem": (lambda p: p.write_text("[1, 2]"), "json", "not a LoRR problem"),
}


@pytest.mark.parametrize("case", sorted(BAD_CASES))
def test_bad_files_are_one_line_errors_naming_the_file(tmp_path: Path, case: str) -> None:
    problem = _copy(tmp_path)
    edit, where, message = BAD_CASES[case]
    edit(problem)
    with pytest.raises(ScenarioError) as info:
        load_lorr(problem)
    text = str(info.value)
    assert "\n" not in text and message in text, text
    assert info.value.source is not None and info.value.source.endswith(where)


def test_bad_problem_through_the_cli(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    problem = _copy(tmp_path)
    _edit_line(problem.parent / "tasks/maze-example_40.tasks", 4, "203,0")
    out = tmp_path / "x.yaml"
    code, _, err = run_main(["convert", str(problem), "--out", str(out)], capsys)
    assert code == 2 and not out.exists()
    assert err.strip().count("\n") == 0 and err.startswith("error: ") and "maze-example_40.tasks: line 5" in err
    code, _, err = run_main(["convert", str(tmp_path / "none.map"), "--out", str(out)], capsys)
    assert code == 2 and "expected MAP SCEN" in err


def test_task_set_in_meta_is_checked(tmp_path: Path) -> None:
    sc = load_lorr(PROBLEMS["maze"][0])
    ts = task_set(sc)
    assert ts is not None
    wall = np.argwhere(sc.obstacles)[0].tolist()
    cases = {
        "task_pool must be an integer >= 1": {**ts.to_meta(), "task_pool": 0},
        "unknown key(s)": {**ts.to_meta(), "pool": 3},
        "tasks[0] must be a list": {**ts.to_meta(), "tasks": [[], [[1, 1]]]},
        "tasks[1] has an errand that is not a [row, col] pair": {**ts.to_meta(), "tasks": [[[1, 1]], [[1, True]]]},
        "tasks[1] errand 2": {**ts.to_meta(), "tasks": [ts.tasks()[0], [ts.tasks()[0][0], wall]]},
        "is outside the 32x32 grid": {**ts.to_meta(), "tasks": [[[32, 0]]]},
    }
    for message, raw in cases.items():
        bad = with_tasks(sc, ts)
        bad.meta[META_KEY] = raw
        path = save_scenario(bad, tmp_path / "bad.yaml")
        with pytest.raises(ScenarioError, match=re.escape(message)):
            task_set(load_scenario(path), path)
    assert TaskSet.from_tasks(ts.tasks(), ts.pool, ts.notes) == ts


def test_lifelong_cli_runs_a_problem_and_its_converted_file(tmp_path: Path,
                                                            capsys: pytest.CaptureFixture[str]) -> None:
    problem = str(PROBLEMS["maze"][0])
    code, out, err = run_main(["lifelong", problem, "--horizon", "150", "--json"], capsys)
    assert code == 0, err
    direct = json.loads(out)
    assert direct["conflicts"] == 0 and direct["tasks_finished"] > 10 and direct["task_pool"] == 60
    converted = tmp_path / "maze.yaml"
    assert run_main(["convert", problem, "--out", str(converted)], capsys)[0] == 0
    code, out, _ = run_main(["lifelong", str(converted), "--horizon", "150", "--json"], capsys)
    again = json.loads(out)
    for d in (direct, again):
        for key in ("step_ms_mean", "step_ms_max", "wall_s"):
            d.pop(key)
    assert code == 0 and again == direct  # the converted file is the same problem
    code, out, err = run_main(["lifelong", problem, "--horizon", "50", "--scheduler", "optimal", "--reassign",
                               "until-pickup", "--switch-penalty", "3"], capsys)
    assert code == 0 and "optimal, 50 steps" in out and "conflicts 0" in out and "not modelled" in err
    assert "reassignments " in out
    plain = tmp_path / "plain.yaml"
    save_scenario(Scenario.from_cells(3, [[0, 0]], [[2, 2]]), plain)
    code, _, err = run_main(["lifelong", str(plain)], capsys)
    assert code == 2 and err.startswith("error: ") and "no task list" in err and err.count("\n") == 1


def test_solve_and_simulate_read_a_problem_file(capsys: pytest.CaptureFixture[str]) -> None:
    problem = str(PROBLEMS["maze"][0])
    code, out, err = run_main(["simulate", problem, "--strategy", "optimal", "--execution", "pibt", "--json"], capsys)
    assert code == 0, err
    res = json.loads(out)
    assert res["agents"] == 40 and res["collisions"] == 0 and res["execution"] == "pibt"
    assert not res["failed"] and res["makespan"] == res["optimal_makespan"] == 30
    code, out, _ = run_main(["solve", problem, "--json"], capsys)
    assert code == 0 and json.loads(out)["makespan"] == 30
    assert not is_lorr_problem(Path(__file__))  # not .json
