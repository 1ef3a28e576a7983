"""The loader of user files (goalassign.fileio) under hostile input.

Every class of bad file is one ``error: FILE: problem`` line and exit code 2: deep nesting,
huge integers, alias bombs, duplicate keys, wrong types that are falsy, FIFOs and devices,
oversized files. A hypothesis fuzz checks that the loader builds exactly what
``yaml.safe_load`` / ``json.loads`` build for valid data, and that arbitrary text ends either in
data or in one short InputError, never in another exception.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from goalassign.errors import InputError
from goalassign.fileio import (
    MAX_ALIAS_NODES,
    MAX_DATA_BYTES,
    MAX_DEPTH,
    MAX_NUMBER_CHARS,
    parse_data,
    read_data,
)
from goalassign.world import Scenario, ScenarioError, load_scenario

GOOD = "size: 6\nagents: [[0, 0], [5, 5]]\ngoals: [[0, 5], [5, 0]]\nobstacles: [[2, 2]]\n"


def cli(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    from goalassign.cli import main

    with pytest.raises(SystemExit) as info:
        main(argv)
    return int(info.value.code or 0), capsys.readouterr().err


def refused(path: Path, capsys: pytest.CaptureFixture[str], *needles: str) -> str:
    """``goalassign solve PATH`` must print one short error line naming the file, exit 2."""
    code, err = cli(["solve", str(path)], capsys)
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and lines[0].startswith(f"error: {path}: "), err[-500:]
    assert len(lines[0]) < 300, len(lines[0])
    for n in needles:
        assert n in lines[0], lines[0]
    return lines[0]


def bomb(levels: int = 9, width: int = 9) -> str:
    out = ["meta:", f"  l0: &l0 [{', '.join(['x'] * width)}]"]
    for i in range(1, levels):
        out.append(f"  l{i}: &l{i} [{', '.join([f'*l{i - 1}'] * width)}]")
    return "\n".join(out) + f"\nsize: 5\nagents: [[0, 0]]\ngoals: *l{levels - 1}\n"


HOSTILE = {
    "deep-flow.yaml": GOOD + "meta: {a: " + "[" * 100_000 + "]" * 100_000 + "}\n",
    "deep-block.yaml": GOOD + "meta:\n" + "".join("  " * (i + 1) + f"k{i}:\n" for i in range(600)) + "  " * 601 + "x: 1\n",
    "deep-compact.yaml": GOOD + "meta:\n  a:\n" + "    " + "- " * 5000 + "1\n",
    "deep.json": json.dumps({"size": 6, "agents": [[0, 0]], "goals": [[1, 1]]})[:-1] + ', "meta": {"a": '
    + "[" * 1000 + "]" * 1000 + "}}",
    "bigint-size.yaml": "size: " + "9" * 5000 + "\nagents: [[0, 0]]\ngoals: [[1, 1]]\n",
    "bigint-cell.yaml": "size: 5\nagents: [[0, " + "1" * 5000 + "]]\ngoals: [[1, 1]]\n",
    "bigint.json": '{"size": 5, "agents": [[0, ' + "1" * 5000 + ']], "goals": [[1, 1]]}',
    "bomb.yaml": bomb(),
    "dup.yaml": "size: 5\nsize: 20\nagents: [[0, 0]]\ngoals: [[1, 1]]\n",
    "dup.json": '{"size": 5, "size": 20, "agents": [[0, 0]], "goals": [[1, 1]]}',
    "binary.yaml": GOOD + "meta: {blob: !!binary aGVsbG8=}\n",
    "python.yaml": GOOD.replace("size: 6", "size: !!python/object/apply:os.getpid []"),
    "two-docs.yaml": GOOD + "---\n" + GOOD,
    "equal-keys.yaml": GOOD + "meta: {1: a, true: b}\n",
    "equal-keys-float.yaml": GOOD + "meta: {1.0: a, 1: b}\n",
}


@pytest.mark.parametrize("name", sorted(HOSTILE))
def test_hostile_file_is_one_line(name: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    p = tmp_path / name
    p.write_text(HOSTILE[name])
    line = refused(p, capsys)
    expect = {"deep": "nest", "bigint": "number of", "bomb": "alias", "dup": "duplicate key", "binary": "tag",
              "python": "tag", "two-docs": "one YAML document", "equal-keys": "the same key once loaded"}
    assert expect[next(k for k in expect if name.startswith(k))] in line


@pytest.mark.parametrize(("key", "value"), [("obstacles", v) for v in ("false", "0", '""', "{}", "true", "1")]
                         + [("meta", v) for v in ("false", "0", '""', "[]", "true", "1")])
def test_falsy_and_wrong_types_are_errors(key: str, value: str, tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    p = tmp_path / "w.yaml"
    text = GOOD.replace("obstacles: [[2, 2]]\n", "") + f"{key}: {value}\n"
    p.write_text(text)
    refused(p, capsys, key, "must be")


def test_meta_of_any_type_and_null_fields(tmp_path: Path) -> None:
    p = tmp_path / "w.yaml"
    p.write_text(GOOD + "meta: {when: 2020-01-01, at: 2020-01-01 10:00:00, 1: one, null: [1, {b: 2}], x: 1.5}\n")
    sc = load_scenario(p)
    assert sc.meta == {"when": "2020-01-01", "at": "2020-01-01T10:00:00", "1": "one", "null": [1, {"b": 2}],
                       "x": 1.5}
    assert json.loads(json.dumps(sc.to_dict()))["meta"] == sc.meta  # JSON-able: the store can hold it
    empty = tmp_path / "e.yaml"
    empty.write_text(GOOD.replace("obstacles: [[2, 2]]", "obstacles:") + "meta:\n")
    assert load_scenario(empty).meta == {} and not load_scenario(empty).obstacles.any()
    for bad in ("size: true", "name: 5"):
        q = tmp_path / "b.yaml"
        q.write_text(GOOD.replace("size: 6", "size: 6" if bad.startswith("name") else bad)
                     + (bad + "\n" if bad.startswith("name") else ""))
        with pytest.raises(ScenarioError):
            load_scenario(q)


def test_fifo_and_devices_do_not_block(tmp_path: Path) -> None:
    fifo = tmp_path / "w.yaml"
    os.mkfifo(fifo)
    for path in (fifo, Path("/dev/zero")):
        # A subprocess with a timeout: a blocking read would hang the test rather than fail it.
        done = subprocess.run([sys.executable, "-c", "from goalassign.cli import main; main()", "solve", str(path)],
                              capture_output=True, text=True, timeout=120)
        assert done.returncode == 2 and "not a regular file" in done.stderr, done.stderr
        assert len(done.stderr.strip().splitlines()) == 1


def test_oversized_file_is_refused_before_reading(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    p = tmp_path / "huge.yaml"
    with p.open("wb") as f:  # sparse: the size says 2 GB, reading it would take minutes
        f.truncate(2 * 1024**3)
    refused(p, capsys, "over the limit", "GOALASSIGN_MAX_FILE_MB")
    small = tmp_path / "small.yaml"
    small.write_text(GOOD)
    monkeypatch.setenv("GOALASSIGN_MAX_FILE_MB", "0.00001")
    refused(small, capsys, "over the limit")
    monkeypatch.setenv("GOALASSIGN_MAX_FILE_MB", "1")
    assert load_scenario(small).k == 2
    assert MAX_DATA_BYTES >= 16 * 1024 * 1024


def test_limits_are_what_the_docs_say() -> None:
    d = MAX_DEPTH - 1  # lists inside the top mapping: MAX_DEPTH collections deep in all
    assert parse_data("a: " + "[" * d + "]" * d) == {"a": _nest(d - 1)}
    assert parse_data('{"a": ' + "[" * d + "]" * d + "}", json_format=True) == {"a": _nest(d - 1)}
    with pytest.raises(InputError, match="nested"):
        parse_data("a: " + "[" * (d + 1) + "]" * (d + 1))
    with pytest.raises(InputError, match="nested"):
        parse_data('{"a": ' + "[" * (d + 1) + "]" * (d + 1) + "}", json_format=True)
    assert parse_data("[" + "7" * MAX_NUMBER_CHARS + "]", json_format=True) == [int("7" * MAX_NUMBER_CHARS)]
    with pytest.raises(InputError, match="number"):
        parse_data("a: " + "7" * (MAX_NUMBER_CHARS + 1))
    # Aliases are fine until they expand to more than MAX_ALIAS_NODES nodes.
    ok = parse_data("a: &a [1, 2, 3]\nb: [*a, *a]\n<<: {c: 1}\n")
    assert ok == {"a": [1, 2, 3], "b": [[1, 2, 3], [1, 2, 3]], "c": 1}
    n = MAX_ALIAS_NODES // 10
    with pytest.raises(InputError, match="alias"):
        parse_data("a: &a [" + ", ".join(["1"] * 10) + "]\nb: [" + ", ".join(["*a"] * (n + 1)) + "]\n")


def _nest(depth: int) -> Any:
    out: list[Any] = []
    for _ in range(depth):
        out = [out]
    return out


def test_error_message_of_a_huge_value_is_short(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    p = tmp_path / "w.yaml"
    p.write_text("size: 5\nagents: [[0, 0]]\ngoals: [[1, " + "[1, 2, 3], " * 200_000 + "2]]\n")
    refused(p, capsys, "goals[0]")


def test_strict_experiment_integers(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    for bad, field in (("trials: true", "trials"), ("trials: 1\nworlds: {preset: paper, count: true}", "count")):
        p = tmp_path / "exp.yaml"
        body = "strategies: [{name: g, policy: greedy}]\n"
        p.write_text(body + (bad if "worlds" in bad else bad + "\nworlds: {preset: paper, count: 2}") + "\n")
        code, err = cli(["run", str(p), "--out", str(tmp_path / "o")], capsys)
        assert code == 2 and field in err and len(err.strip().splitlines()) == 1, err
        assert not (tmp_path / "o").exists()


def test_movingai_padding_is_compact(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    for h, w in ((1, 4096), (2000, 2)):
        m = tmp_path / f"m{h}x{w}.map"
        rows = ["." * w for _ in range(h)]
        m.write_text(f"type octile\nheight {h}\nwidth {w}\nmap\n" + "\n".join(rows) + "\n")
        s = tmp_path / f"m{h}x{w}.scen"
        cells = [(x, 0) for x in range(4)] if h == 1 else [(0, y) for y in range(4)]
        goals = [(w - 1 - x, 0) for x in range(4)] if h == 1 else [(1, h - 1 - y) for y in range(4)]
        s.write_text("version 1\n" + "".join(f"0\t{m.name}\t{w}\t{h}\t{a[0]}\t{a[1]}\t{g[0]}\t{g[1]}\t1\n"
                                             for a, g in zip(cells, goals, strict=True)))
        out = tmp_path / f"m{h}x{w}.yaml"
        code, err = cli(["convert", str(m), str(s), "--agents", "4", "--out", str(out)], capsys)
        assert code == 0, err
        assert out.stat().st_size < 2000  # the padding is rectangles, not millions of cells
        sc = load_scenario(out)
        n = max(h, w)
        assert sc.size == n and int(sc.obstacles.sum()) == n * n - h * w
        assert not sc.obstacles[:h, :w].any()
        again = tmp_path / f"again{h}x{w}.yaml"
        from goalassign.world import save_scenario

        save_scenario(sc, again)
        assert load_scenario(again) == sc and again.read_text() == out.read_text()


def test_obstacle_rects_are_validated() -> None:
    base = {"size": 5, "agents": [[0, 0]], "goals": [[4, 4]]}
    sc = Scenario.from_dict({**base, "obstacle_rects": [[1, 1, 2, 3]], "obstacles": [[4, 0]]})
    assert int(sc.obstacles.sum()) == 7 and sc.to_dict()["obstacles"] == [[4, 0]]
    for rects in ([[0, 0, 0, 0]], [[3, 3, 2, 2]], [[0, 0, 9, 9]], [[1, 1, True, 2]], "x", [[1, 1, 2]]):
        with pytest.raises(ScenarioError):
            Scenario.from_dict({**base, "obstacle_rects": rects})


# ------------------------------------------------------------------ fuzz

scalars = st.one_of(st.none(), st.booleans(), st.integers(-10**30, 10**30),
                    st.floats(allow_nan=False, allow_infinity=False), st.text(max_size=20))
data_trees = st.recursive(scalars, lambda kids: st.one_of(st.lists(kids, max_size=5),
                                                         st.dictionaries(st.text(max_size=8), kids, max_size=5)),
                          max_leaves=30)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data_trees, st.booleans())
def test_fuzz_same_values_as_safe_load(tree: Any, flow: bool) -> None:
    text = yaml.safe_dump(tree, default_flow_style=flow, allow_unicode=True)
    assert parse_data(text) == yaml.safe_load(text)
    dumped = json.dumps(tree)
    assert parse_data(dumped, json_format=True) == json.loads(dumped)


def _mutate(text: str, cuts: list[tuple[int, str]]) -> str:
    for pos, piece in cuts:
        i = pos % (len(text) + 1)
        text = text[:i] + piece + text[i + 1:]
    return text


pieces = st.sampled_from(["[", "]", "{", "}", ":", "- ", "&a ", "*a", "<<: ", "!!", "\n", "  ", "\t", '"', "'",
                          "9" * 200, "true", "~", ",", "? ", "#", "%YAML 1.1\n", "---\n", "\x00", "\ufeff"])


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(st.integers(0, 10_000), pieces), max_size=8), st.booleans())
def test_fuzz_bad_files_are_data_or_one_line(tmp_path_factory: pytest.TempPathFactory,
                                             cuts: list[tuple[int, str]], as_json: bool) -> None:
    text = _mutate(json.dumps(yaml.safe_load(GOOD)) if as_json else GOOD + "meta: {a: &a [1, 2], b: *a}\n", cuts)
    p = tmp_path_factory.mktemp("fuzz") / ("w.json" if as_json else "w.yaml")
    p.write_text(text, encoding="utf-8")
    try:
        read_data(p, ScenarioError)
        load_scenario(p)
    except ScenarioError as exc:
        msg = str(exc)
        assert "\n" not in msg and len(msg) < 300 + len(str(p)), msg


def test_keys_equal_in_python_are_named_as_such() -> None:
    """``1`` and ``true`` are two YAML keys but one Python key: refused, saying so (not as a duplicate key,
    which the file does not have), and a real duplicate is still called one."""
    with pytest.raises(InputError, match=r"line 1: keys 1 and True are the same key once loaded .*quote them"):
        parse_data("meta: {1: a, true: b}")
    with pytest.raises(InputError, match="line 2: duplicate key 'a'"):
        parse_data("x: 1\nmeta: {a: 1, a: 2}")
    assert parse_data("meta: {'1': a, 'true': b, 1: c}") == {"meta": {"1": "a", "true": "b", 1: "c"}}


# ------------------------------------------------------------------ other inputs that were silently accepted


def test_generator_overrides_are_strict(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    p = tmp_path / "exp.yaml"
    p.write_text("worlds: {preset: paper, count: 2, overrides: {agents: [true, 3]}}\n"
                 "strategies: [{name: g, policy: greedy}]\n")
    code, err = cli(["run", str(p), "--out", str(tmp_path / "o")], capsys)
    assert code == 2 and "overrides.agents" in err and len(err.strip().splitlines()) == 1, err


def test_obstacles_with_density_is_an_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, err = cli(["generate", "--obstacles", "5", "--density", "0.2", "--count", "1", "--out", str(tmp_path)],
                    capsys)
    assert code == 2 and "--obstacles and --density" in err
    assert not list(tmp_path.iterdir())


def test_layout_worlds_keep_their_layout() -> None:
    from goalassign.generate import PRESETS, generate_one

    sc, _ = generate_one(PRESETS["maze-32"], 0, 0)
    assert sc.meta["layout"] == "maze" and sc.meta["seed"] == 0 and sc.meta["index"] == 0


def test_bench_refuses_two_strategies_with_one_name() -> None:
    from goalassign.bench import summarise
    from goalassign.spec import StrategySpec

    specs = [StrategySpec(policy="greedy", name="same"), StrategySpec(policy="random", name="same")]
    with pytest.raises(InputError, match="named 'same'"):
        summarise([], specs)
