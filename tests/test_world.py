"""Scenarios: loading, saving, labels and validation (one-line errors naming the file)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from goalassign.world import (
    MAX_AGENTS,
    MAX_SIZE,
    Scenario,
    ScenarioError,
    goal_index,
    goal_label,
    load_scenario,
    save_scenario,
)


def test_load_reference_yaml(world_file: Path) -> None:
    sc = load_scenario(world_file)
    assert sc.size == 5 and sc.k == 2 and sc.name == "world"
    assert sc.agents.tolist() == [[3, 1], [3, 4]]
    assert sc.goals.tolist() == [[1, 4], [0, 0]]
    assert sc.obstacle_cells == [(2, 2), (3, 3)]
    assert sc.obstacles[3, 3] and sc.obstacles[2, 2] and sc.obstacles.sum() == 2
    assert sc.goal_labels == ["A", "B"]


@pytest.mark.parametrize("suffix", [".yaml", ".yml", ".json"])
def test_save_load_roundtrip(tmp_path: Path, world_file: Path, suffix: str) -> None:
    sc = load_scenario(world_file)
    out = save_scenario(sc, tmp_path / f"copy{suffix}")
    again = load_scenario(out)
    assert again == sc
    assert not list(tmp_path.glob("*.tmp"))


def test_json_and_no_obstacles(write_file: Callable[[str, str], Path]) -> None:
    sc = load_scenario(write_file("w.json", '{"size": 3, "agents": [[0, 0]], "goals": [[2, 2]]}'))
    assert sc.k == 1 and not sc.obstacles.any()
    sc = load_scenario(write_file("w.yaml", "size: 3\nagents: [[0, 0]]\ngoals: [[2, 2]]\nobstacles: []\n"))
    assert not sc.obstacles.any()


def test_goal_labels() -> None:
    assert [goal_label(i) for i in (0, 1, 25, 26, 27, 51, 52, 701, 702)] == [
        "A", "B", "Z", "AA", "AB", "AZ", "BA", "ZZ", "AAA"
    ]
    for i in range(0, 3000, 7):
        assert goal_index(goal_label(i)) == i
    assert goal_index(" b ") == 1
    for bad in ("", "1", "A1", "é"):
        with pytest.raises(ValueError):
            goal_index(bad)
    with pytest.raises(ValueError):
        goal_label(-1)


def test_equality_and_unhashable() -> None:
    a = Scenario.from_cells(3, [[0, 0]], [[1, 1]], [[2, 2]])
    b = Scenario.from_cells(3, [[0, 0]], [[1, 1]], [[2, 2]], name="other")
    c = Scenario.from_cells(3, [[0, 0]], [[1, 1]])
    assert a == b and a != c
    with pytest.raises(TypeError):
        hash(a)


BAD = [
    ("missing.yaml", "size: 5\nagents: [[0, 0]]\n", "missing key 'goals'"),
    ("nosize.yaml", "agents: [[0, 0]]\ngoals: [[1, 1]]\n", "missing key 'size'"),
    ("list.yaml", "- 1\n- 2\n", "expected a mapping"),
    ("empty.yaml", "", "expected a mapping"),
    ("unknown.yaml", "size: 5\nagents: [[0, 0]]\ngoals: [[1, 1]]\ncolour: red\n", "unknown key(s): colour"),
    ("sizestr.yaml", "size: '5'\nagents: [[0, 0]]\ngoals: [[1, 1]]\n", "'size' must be an integer"),
    ("sizefloat.yaml", "size: 5.5\nagents: [[0, 0]]\ngoals: [[1, 1]]\n", "'size' must be an integer"),
    ("sizebool.yaml", "size: true\nagents: [[0, 0]]\ngoals: [[1, 1]]\n", "'size' must be an integer"),
    ("size0.yaml", "size: 0\nagents: [[0, 0]]\ngoals: [[1, 1]]\n", "'size' must be between 1"),
    ("absurd.yaml", f"size: {MAX_SIZE + 1}\nagents: [[0, 0]]\ngoals: [[1, 1]]\n", "'size' must be between 1"),
    ("agentsmap.yaml", "size: 5\nagents: {a: 1}\ngoals: [[1, 1]]\n", "'agents' must be a list"),
    ("triple.yaml", "size: 5\nagents: [[0, 0, 0]]\ngoals: [[1, 1]]\n", "agents[0] must be a [row, col] pair"),
    ("scalar.yaml", "size: 5\nagents: [3]\ngoals: [[1, 1]]\n", "agents[0] must be a [row, col] pair"),
    ("float.yaml", "size: 5\nagents: [[0, 1.5]]\ngoals: [[1, 1]]\n", "agents[0] has a non-integer coordinate"),
    ("strcell.yaml", "size: 5\nagents: [[0, 0]]\ngoals: [['1', 1]]\n", "goals[0] has a non-integer coordinate"),
    ("boolcell.yaml", "size: 5\nagents: [[0, true]]\ngoals: [[1, 1]]\n", "non-integer coordinate"),
    ("oob.yaml", "size: 5\nagents: [[0, 5]]\ngoals: [[1, 1]]\n", "agents[0] = [0, 5] is outside the 5x5 grid"),
    ("neg.yaml", "size: 5\nagents: [[0, 0]]\ngoals: [[-1, 1]]\n", "goals[0] = [-1, 1] is outside"),
    ("obsoob.yaml", "size: 5\nagents: [[0, 0]]\ngoals: [[1, 1]]\nobstacles: [[9, 9]]\n", "obstacles[0] = [9, 9] is outside"),
    ("twice.yaml", "size: 5\nagents: [[0, 0], [0, 0]]\ngoals: [[1, 1], [2, 2]]\n", "cell [0, 0] is used twice (agent 1 and agent 2)"),
    ("goalagent.yaml", "size: 5\nagents: [[0, 0]]\ngoals: [[0, 0]]\n", "cell [0, 0] is used twice (agent 1 and goal A)"),
    ("obsgoal.yaml", "size: 5\nagents: [[0, 0]]\ngoals: [[1, 1]]\nobstacles: [[1, 1]]\n", "(goal A and obstacle 1)"),
    ("count.yaml", "size: 5\nagents: [[0, 0], [0, 1]]\ngoals: [[1, 1]]\n", "2 agents but 1 goals"),
    ("noagents.yaml", "size: 5\nagents: []\ngoals: []\n", "the scenario has no agents"),
    ("badyaml.yaml", "size: 5\nagents: [[0, 0]\ngoals: [[1, 1]]\n", "invalid YAML at line"),
    ("badjson.json", '{"size": 5, "agents": [[0, 0]],}', "invalid JSON at line 1"),
    ("meta.yaml", "size: 5\nagents: [[0, 0]]\ngoals: [[1, 1]]\nmeta: 3\n", "'meta' must be a mapping"),
]


@pytest.mark.parametrize(("name", "text", "message"), BAD, ids=[b[0] for b in BAD])
def test_bad_scenarios(write_file: Callable[[str, str], Path], name: str, text: str, message: str) -> None:
    path = write_file(name, text)
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    msg = str(info.value)
    assert "\n" not in msg
    assert msg.startswith(f"{path}: ")
    assert message in msg


def test_unreadable_paths(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match="no such file"):
        load_scenario(tmp_path / "nope.yaml")
    with pytest.raises(ScenarioError, match="is a directory"):
        load_scenario(tmp_path)
    binary = tmp_path / "bin.yaml"
    binary.write_bytes(b"\xff\xfe\x00size")
    with pytest.raises(ScenarioError, match="cannot read"):
        load_scenario(binary)


def test_too_many_agents() -> None:
    n = MAX_AGENTS + 1
    cells = [[i // 200, i % 200] for i in range(2 * n)]
    with pytest.raises(ScenarioError, match="exceeds the limit"):
        Scenario.from_cells(400, cells[:n], cells[n:])


def test_from_cells_accepts_numpy() -> None:
    sc = Scenario.from_cells(np.int64(4), np.array([[0, 0], [1, 1]]), np.array([[2, 2], [3, 3]]))
    assert sc.k == 2 and sc.agents.dtype == np.int64
