"""MovingAI .map/.scen parsing, coordinate conversion, padding, errors and the CLI."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from goalassign import ScenarioError, load_scenario
from goalassign.cli import cli
from goalassign.distance import Distances
from goalassign.movingai import from_cell, load_movingai, parse_map, parse_scen, to_cell

# 5 wide, 3 high. Line y=0 is the TOP line of the file.
MAP = """type octile
height 3
width 5
map
.@..T
..S.W
G...O
"""

SCEN = """version 1
0\tsmall.map\t5\t3\t0\t0\t3\t0\t3.0
0\tsmall.map\t5\t3\t0\t2\t2\t1\t2.4
1\tsmall.map\t5\t3\t3\t2\t1\t1\t2.4
"""


def write(tmp_path: Path, map_text: str = MAP, scen_text: str = SCEN) -> tuple[Path, Path]:
    m = tmp_path / "small.map"
    s = tmp_path / "small.map.scen"
    m.write_text(map_text)
    s.write_text(scen_text)
    return m, s


def test_parse_map(tmp_path: Path) -> None:
    m, _ = write(tmp_path)
    mp = parse_map(m)
    assert (mp.height, mp.width) == (3, 5)
    # blocked[y, x] in file orientation: @ at (1,0), T at (4,0), W at (4,1), O at (4,2); S and G free
    assert sorted(zip(*np.nonzero(mp.blocked.T), strict=True)) == [(1, 0), (4, 0), (4, 1), (4, 2)]


def test_parse_scen(tmp_path: Path) -> None:
    _, s = write(tmp_path)
    entries = parse_scen(s)
    assert len(entries) == 3
    assert entries[1].start == (0, 2) and entries[1].goal == (2, 1) and entries[1].map_name == "small.map"
    assert entries[2].bucket == 1 and entries[2].optimal_length == pytest.approx(2.4)


def test_coordinate_conversion() -> None:
    # (x, y) with y down from the top line -> (row, col) with row 0 at the bottom
    assert to_cell(0, 0, 3) == (2, 0)
    assert to_cell(4, 2, 3) == (0, 4)
    assert from_cell(*to_cell(3, 1, 3), 3) == (3, 1)


def test_load_movingai_converts_and_pads(tmp_path: Path) -> None:
    m, s = write(tmp_path)
    sc = load_movingai(m, s, 2)
    assert sc.size == 5 and sc.k == 2
    assert sc.agents.tolist() == [[2, 0], [0, 0]]  # (0,0) is top-left -> row 2; (0,2) bottom-left -> row 0
    assert sc.goals.tolist() == [[2, 3], [1, 2]]
    # map cells keep their place: '@' at x=1,y=0 -> (2, 1); 'O' at x=4,y=2 -> (0, 4)
    assert sc.obstacles[2, 1] and sc.obstacles[0, 4] and sc.obstacles[2, 4] and sc.obstacles[1, 4]
    assert not sc.obstacles[1, 2]  # swamp is free
    # padding: rows 3 and 4 (above the map's top line) are obstacles, nothing else is added
    assert sc.obstacles[3:].all()
    assert int(sc.obstacles[:3].sum()) == 4
    d = Distances(sc)
    # BFS distances, not the file's octile lengths: agent 1 (2,0) -> goal A (2,3) goes around '@'
    assert d.matrix[0, 0] == 5
    assert sc.meta["map"] == "small.map"


def test_tall_map_pads_columns(tmp_path: Path) -> None:
    tall = "type octile\nheight 4\nwidth 2\nmap\n..\n.@\n..\n..\n"
    scen = "version 1\n0\tt.map\t2\t4\t0\t0\t1\t3\t3\n"
    m, s = write(tmp_path, tall, scen)
    sc = load_movingai(m, s, 1)
    assert sc.size == 4
    assert sc.obstacles[:, 2:].all() and sc.obstacles[2, 1] and int(sc.obstacles[:, :2].sum()) == 1
    assert sc.agents.tolist() == [[3, 0]] and sc.goals.tolist() == [[0, 1]]


@pytest.mark.parametrize(
    ("map_text", "scen_text", "k", "message"),
    [
        (MAP, SCEN, 4, "asked for 4 agents but the file has 3 lines"),
        (MAP.replace("height 3", "height 4"), SCEN, 1, "grid lines"),
        (MAP.replace("G...O", "G..XO"), SCEN, 1, "unknown map character 'X'"),
        (MAP.replace("G...O", "G...OO"), SCEN, 1, "characters, the header says width 5"),
        (MAP.replace("type octile\n", ""), SCEN, 1, "type"),
        (MAP, SCEN.replace("version 1", "vers"), 1, "version 1"),
        (MAP, SCEN.replace("\t3.0", ""), 1, "expected 9 fields"),
        (MAP, SCEN.replace("5\t3\t0\t0\t3\t0", "5\t3\t1\t0\t3\t0"), 1, "start (1, 0) is on a blocked cell"),
        (MAP, SCEN.replace("5\t3\t0\t0\t3\t0", "5\t3\t0\t0\t9\t0"), 1, "goal (9, 0) is outside"),
        (MAP, SCEN.replace("small.map\t5\t3\t0\t0", "small.map\t6\t3\t0\t0"), 1, "written for a 6x3 map"),
        (MAP, SCEN.replace("3\t2\t1\t1", "0\t0\t1\t1"), 3, "agents and goals need distinct cells"),
        (MAP, SCEN.replace("\t0\t0\t3\t0\t3.0", "\tx\t0\t3\t0\t3.0"), 1, "non-numeric"),
    ],
)
def test_errors_are_one_line_and_name_the_file(tmp_path: Path, map_text: str, scen_text: str, k: int,
                                               message: str) -> None:
    m, s = write(tmp_path, map_text, scen_text)
    with pytest.raises(ScenarioError) as err:
        load_movingai(m, s, k)
    text = str(err.value)
    assert message in text and "\n" not in text
    assert "small.map" in text


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match="no such file"):
        load_movingai(tmp_path / "none.map", tmp_path / "none.scen", 1)


def test_convert_and_cli_inputs(tmp_path: Path) -> None:
    m, s = write(tmp_path)
    out = tmp_path / "w.yaml"
    runner = CliRunner()
    res = runner.invoke(cli, ["convert", str(m), str(s), "--agents", "3", "--out", str(out)])
    assert res.exit_code == 0, res.output
    sc = load_scenario(out)
    assert sc == load_movingai(m, s, 3)
    res = runner.invoke(cli, ["solve", "--map", str(m), "--scen", str(s), "--agents", "2", "--json"])
    assert res.exit_code == 0, res.output
    rec = json.loads(res.output.strip().splitlines()[-1])
    assert rec["agents"] == 2 and rec["feasible"]
    res = runner.invoke(cli, ["simulate", "--map", str(m), "--scen", str(s), "--agents", "2", "--strategy",
                              "greedy", "--json"])
    assert res.exit_code == 0, res.output
    res = runner.invoke(cli, ["bench", "--map", str(m), "--scen", str(s), "--agents", "3", "--strategies",
                              "optimal,auction", "--json", "--workers", "1"])
    assert res.exit_code == 0, res.output
    summary = json.loads(res.output.strip().splitlines()[-1])
    assert summary["worlds"] == 1 and set(summary["strategies"]) == {"optimal", "auction"}


def test_cli_error_is_one_line(tmp_path: Path) -> None:
    from goalassign.cli import main

    m, s = write(tmp_path)
    with pytest.raises(SystemExit) as code:
        main(["convert", str(m), str(s), "--agents", "9", "--out", str(tmp_path / "x.yaml")])
    assert code.value.code == 2


def test_convert_to_unwritable_place_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from goalassign.cli import main

    m, s = write(tmp_path)
    with pytest.raises(SystemExit) as code:
        main(["convert", str(m), str(s), "--agents", "1", "--out", str(tmp_path / "no" / "such" / "x.yaml")])
    err = capsys.readouterr().err
    assert code.value.code == 2 and err.startswith("error: ") and len(err.strip().splitlines()) == 1


def test_error_line_numbers_count_blank_lines(tmp_path: Path) -> None:
    m = tmp_path / "m.map"
    m.write_text("type octile\nheight 3\nwidth 3\nmap\n...\n.@.\n...\n")
    s = tmp_path / "m.scen"
    s.write_text("version 1\n\n0\tm.map\t3\t3\t0\t0\t2\t2\t4\n\n0\tm.map\t3\t3\t2\t2\t1\t0\t4\n")
    with pytest.raises(ScenarioError, match=r"line 3: goal \(2, 2\) is also the start of line 5"):
        load_movingai(m, s, 2)
