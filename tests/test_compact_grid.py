"""``obstacle_mask``: the compact form of a big grid's obstacles (goalassign.gridmask).

Round trips through YAML and JSON, what ``generate`` and ``convert`` write, strict validation
(one line naming the file and the problem), and a hypothesis fuzz of masks and of broken rows.
"""

from __future__ import annotations

import base64
import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from goalassign.cli import cli
from goalassign.generate import GeneratorSpec, generate_one
from goalassign.gridmask import COMPACT_MIN_SIZE, decode_mask, encode_mask, prefer_mask, row_chars
from goalassign.world import Scenario, ScenarioError, load_scenario, save_scenario


def _world(size: int, density: float = 0.2, k: int = 5, seed: int = 0) -> Scenario:
    sc, _ = generate_one(GeneratorSpec(size=size, agents=(k, k), obstacles=None, density=density,
                                       require_reachable=False), seed, 0)
    return sc


def _raw(path: Path) -> dict:
    from goalassign.fileio import read_data

    data = read_data(path)
    assert isinstance(data, dict)
    return data


@pytest.mark.parametrize("suffix", ["yaml", "json"])
def test_round_trip_and_automatic_choice(tmp_path: Path, suffix: str) -> None:
    big = _world(COMPACT_MIN_SIZE + 13, k=40)  # 77 wide: rows of 10 bytes, 3 unused bits
    small = _world(COMPACT_MIN_SIZE)
    for sc, compact in ((big, True), (small, False)):
        p = save_scenario(sc, tmp_path / f"w{sc.size}.{suffix}")
        data = _raw(p)
        assert ("obstacle_mask" in data) == compact and ("obstacles" in data) != compact
        back = load_scenario(p)
        assert back == sc and back.name == sc.name and back.meta == sc.meta
        cells = save_scenario(sc, tmp_path / f"c{sc.size}.{suffix}", compact=False)
        assert load_scenario(cells) == sc
        if compact:
            assert p.stat().st_size < cells.stat().st_size / 3
    forced = save_scenario(small, tmp_path / f"forced.{suffix}", compact=True)
    assert "obstacle_mask" in _raw(forced) and load_scenario(forced) == small
    empty = Scenario.from_cells(100, [[0, 0]], [[99, 99]])
    assert "obstacle_mask" not in _raw(save_scenario(empty, tmp_path / f"empty.{suffix}"))  # no obstacles: cells


def test_mask_layout_is_row_zero_first_msb_first() -> None:
    mask = np.zeros((9, 9), dtype=bool)
    mask[0, 0] = mask[0, 8] = mask[3, 1] = True
    rows = encode_mask(mask)
    assert len(rows) == 9 and all(len(r) == row_chars(9) == 4 for r in rows)
    assert base64.b64decode(rows[0]) == bytes([0b1000_0000, 0b1000_0000])
    assert base64.b64decode(rows[3]) == bytes([0b0100_0000, 0])
    assert np.array_equal(decode_mask(rows, 9), mask)


def test_generate_and_convert_write_masks_and_every_command_reads_them(tmp_path: Path) -> None:
    runner = CliRunner()
    out = tmp_path / "worlds"
    res = runner.invoke(cli, ["generate", "--preset", "scale-256", "--agents", "30", "--count", "1", "--out", str(out)])
    assert res.exit_code == 0, res.output
    (path,) = out.iterdir()
    assert len(_raw(path)["obstacle_mask"]) == 256
    sc = load_scenario(path)
    from goalassign.distance import Distances
    from goalassign.solvers import optimal

    res = runner.invoke(cli, ["solve", str(path), "--json"])
    assert res.exit_code == 0 and json.loads(res.output)["makespan"] == optimal(Distances(sc).matrix).makespan
    res = runner.invoke(cli, ["simulate", str(path), "--strategy", "greedy", "--json"])
    assert res.exit_code == 0 and json.loads(res.output)["optimal_makespan"] is not None
    cells = save_scenario(sc, tmp_path / "cells.yaml", compact=False)
    res2 = runner.invoke(cli, ["simulate", str(cells), "--strategy", "greedy", "--json"])
    assert {k: v for k, v in json.loads(res.output).items() if k != "file"} == \
        {k: v for k, v in json.loads(res2.output).items() if k != "file"}

    # convert: a 100x70 MovingAI map with scattered walls, padded to 100x100
    rng = np.random.default_rng(1)
    walls = rng.random((100, 70)) < 0.25
    lines = ["type octile", "height 100", "width 70", "map"] + ["".join("@" if w else "." for w in row) for row in walls]
    (tmp_path / "m.map").write_text("\n".join(lines) + "\n")
    free = np.argwhere(~walls)[rng.permutation(int((~walls).sum()))[:6]]
    scen = ["version 1"] + [f"0\tm.map\t70\t100\t{x0}\t{y0}\t{x1}\t{y1}\t0"
                            for (y0, x0), (y1, x1) in zip(free[:3].tolist(), free[3:].tolist(), strict=True)]
    (tmp_path / "m.scen").write_text("\n".join(scen) + "\n")
    res = runner.invoke(cli, ["convert", str(tmp_path / "m.map"), str(tmp_path / "m.scen"), "--agents", "3",
                              "--out", str(tmp_path / "m.json")])
    assert res.exit_code == 0, res.output
    data = _raw(tmp_path / "m.json")
    assert "obstacle_mask" in data and "obstacle_rects" not in data
    from goalassign.movingai import load_movingai

    assert load_scenario(tmp_path / "m.json") == load_movingai(tmp_path / "m.map", tmp_path / "m.scen", 3)


def _bad(data: dict, tmp_path: Path, match: str, capsys: pytest.CaptureFixture[str]) -> None:
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(data))
    with pytest.raises(ScenarioError, match=match) as err:
        load_scenario(p)
    msg = str(err.value)
    assert "\n" not in msg and str(p) in msg and len(msg) < 300 + len(str(p)), msg
    from goalassign.cli import main

    capsys.readouterr()
    with pytest.raises(SystemExit) as info:
        main(["solve", str(p)])
    line = capsys.readouterr().err
    assert info.value.code == 2 and line.startswith(f"error: {p}: ") and line.count("\n") == 1, line


def test_bad_masks_are_one_line_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    size = 10
    mask = np.zeros((size, size), dtype=bool)
    mask[5, 5] = True
    rows = encode_mask(mask)
    base = {"size": size, "agents": [[0, 0]], "goals": [[9, 9]], "obstacle_mask": rows}
    assert Scenario.from_dict(base).obstacles.sum() == 1
    def bad(upd: dict, match: str) -> None:
        _bad({**base, **upd}, tmp_path, match, capsys)

    bad({"obstacle_mask": "AAA="}, "must be a list of 10 base64 row strings")
    bad({"obstacle_mask": rows[:-1]}, "has 9 rows; a 10x10 grid needs 10")
    bad({"obstacle_mask": [*rows[:3], 7, *rows[4:]]}, r"obstacle_mask\[3\] must be a base64 string")
    bad({"obstacle_mask": [*rows[:2], "AAAAAA==", *rows[3:]]},
        r"obstacle_mask\[2\] has 8 characters; a row of 10 cells needs 4")
    for junk in ("AA A", "AA*=", "A===", "AAB=", "AB=="):  # alphabet, padding, stray bits, one byte short
        bad({"obstacle_mask": [junk, *rows[1:]]}, r"obstacle_mask\[0\] is not the standard base64 of 2 bytes")
    bad({"obstacle_mask": [*rows[:7], base64.b64encode(bytes([0, 1])).decode(), *rows[8:]]},
        r"obstacle_mask\[7\] sets bits past column 9")
    bad({"agents": [[5, 5]]}, r"cell \[5, 5\] of agent 1 is an obstacle of obstacle_mask")
    bad({"goals": [[5, 5]]}, r"cell \[5, 5\] of goal A is an obstacle of obstacle_mask")
    bad({"obstacles": [[5, 5]]}, r"cell \[5, 5\] of obstacle 1 is an obstacle of obstacle_mask")
    both = Scenario.from_dict({**base, "obstacles": [[1, 1]], "obstacle_rects": [[7, 0, 8, 1]]})
    assert int(both.obstacles.sum()) == 6  # the forms add up


def test_prefer_mask_threshold() -> None:
    assert not prefer_mask(COMPACT_MIN_SIZE, 10**6)
    assert not prefer_mask(256, 100)
    assert prefer_mask(256, 256 * 256 // 5)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(1, 40), st.floats(0, 1), st.integers(0, 2**32 - 1))
def test_fuzz_masks_round_trip(size: int, density: float, seed: int) -> None:
    mask = np.random.default_rng(seed).random((size, size)) < density
    rows = encode_mask(mask)
    assert all(len(r) == row_chars(size) for r in rows)
    assert np.array_equal(decode_mask(rows, size), mask)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(1, 30), st.integers(0, 2**32 - 1), st.integers(0, 10_000), st.text(max_size=3))
def test_fuzz_broken_rows_are_rejected_or_read_exactly(size: int, seed: int, pos: int, piece: str) -> None:
    """A row with characters replaced either still encodes a valid row (and then reads back as itself) or fails
    with one short ScenarioError; never another exception."""
    mask = np.random.default_rng(seed).random((size, size)) < 0.3
    rows = encode_mask(mask)
    r = pos % size
    i = pos % (len(rows[r]) + 1)
    rows[r] = rows[r][:i] + piece + rows[r][i + len(piece):]
    try:
        got = decode_mask(rows, size, "f.yaml", ScenarioError)
    except ScenarioError as exc:
        assert "\n" not in str(exc) and len(str(exc)) < 300 and f"obstacle_mask[{r}]" in str(exc)
    else:
        assert encode_mask(got) == rows
