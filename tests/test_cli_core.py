"""The core commands: generate, solve, simulate, bench (JSON shapes and one-line errors, exit 2)."""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest

from clihelp import run_main
from goalassign import load_scenario, run_strategy
from goalassign.distance import Distances
from goalassign.solvers import optimal

SCRIPT = Path(sys.executable).with_name("goalassign")


def one_line_error(code: int, err: str) -> str:
    assert code == 2
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("error: ")
    return lines[0]


def test_generate_then_solve_and_simulate(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out_dir = tmp_path / "worlds"
    code, _, err = run_main(["generate", "--count", "4", "--seed", "3", "--out", str(out_dir)], capsys)
    assert code == 0 and "wrote 4 worlds" in err and "draws rejected as unreachable" in err
    files = sorted(out_dir.glob("*.yaml"))
    assert [f.name for f in files] == [f"w0000{i}.yaml" for i in range(4)]

    code, out, _ = run_main(["solve", "--json", *map(str, files)], capsys)
    assert code == 0
    recs = [json.loads(line) for line in out.splitlines()]
    assert len(recs) == 4
    for f, rec in zip(files, recs, strict=True):
        assert {"file", "assignment", "makespan", "sum_of_costs", "feasible"} <= set(rec)
        a = optimal(Distances(load_scenario(f)).matrix)
        assert rec["file"] == str(f) and rec["feasible"] is True
        assert (rec["makespan"], rec["sum_of_costs"]) == (a.makespan, a.sum_of_costs)
        assert rec["assignment"] == a.as_dict() and set(rec["assignment"]) == {str(i + 1) for i in range(len(a.goal_of))}

    code, out, _ = run_main(["simulate", "--strategy", "greedy", "--json", "--paths", str(files[0])], capsys)
    rec = json.loads(out)
    assert {"file", "strategy", "makespan", "failed", "collisions", "finished_on", "arrivals", "paths"} <= set(rec)
    res = run_strategy(load_scenario(files[0]), "greedy")
    assert rec["strategy"] == "greedy" and rec["makespan"] == res.makespan and rec["failed"] is False
    assert list(rec["arrivals"]) == [str(i + 1) for i in range(res.agents)]
    assert all(isinstance(v, str) for v in rec["finished_on"].values())

    code, out, _ = run_main(["solve", str(files[0])], capsys)
    assert code == 0 and "makespan" in out and "1->" in out
    code, out, _ = run_main(["simulate", "--strategy", "random", "--seed", "1", str(files[0])], capsys)
    assert code == 0 and "random (static" in out


def test_solve_infeasible_and_brute_force(write_file: Callable[[str, str], Path],
                                          capsys: pytest.CaptureFixture[str]) -> None:
    f = write_file("walled.yaml", "size: 3\nagents: [[0, 0], [2, 2]]\ngoals: [[1, 1], [2, 1]]\n"
                                  "obstacles: [[0, 1], [1, 0]]\n")
    code, out, _ = run_main(["solve", "--json", str(f)], capsys)
    rec = json.loads(out)
    assert code == 0 and rec["feasible"] is False and rec["makespan"] is None
    code, out, _ = run_main(["solve", "--solver", "brute-force", str(f)], capsys)
    assert code == 0 and "infeasible" in out
    code, out, _ = run_main(["simulate", "--strategy", "greedy", "--json", str(f)], capsys)
    rec = json.loads(out)
    assert rec["failed"] is True and rec["makespan"] == 100 and rec["arrivals"]["1"] is None


def test_bench_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run_main(["bench", "--worlds", "12", "--workers", "1", "--json",
                             "--out", str(tmp_path / "b")], capsys)
    assert code == 0
    data = json.loads(out.splitlines()[0])
    assert data["worlds"] == 12 and data["preset"] == "paper"
    assert set(data["strategies"]) == {"optimal", "min-sum", "greedy", "random"}
    g = data["strategies"]["greedy"]
    assert g["episodes"] == 12 and g["column"] == "reference" and g["paper"] == 17.93
    assert data["strategies"]["optimal"]["gap_to_optimal"]["mean"] == 0
    assert (tmp_path / "b" / "episodes.csv").exists() and (tmp_path / "b" / "summary.json").exists()
    code, out, _ = run_main(["bench", "--worlds", "6", "--workers", "1", "--strategies", "greedy"], capsys)
    assert code == 0 and "greedy" in out and "17.93" in out


def test_bench_same_rows_with_two_workers() -> None:
    from goalassign.bench import run_bench
    from goalassign.spec import StrategySpec

    specs = [StrategySpec(policy=p) for p in ("greedy", "random")]
    one = run_bench(specs, worlds=24, seed=5, workers=1)
    two = run_bench(specs, worlds=24, seed=5, workers=2)
    assert one == two


BAD_FILES = [
    ("missing.yaml", "size: 5\nagents: [[0, 0]]\n", "missing key 'goals'"),
    ("twice.yaml", "size: 5\nagents: [[0, 0], [0, 0]]\ngoals: [[1, 1], [2, 2]]\n", "used twice"),
    ("count.yaml", "size: 5\nagents: [[0, 0], [0, 1]]\ngoals: [[1, 1]]\n", "2 agents but 1 goals"),
    ("oob.yaml", "size: 5\nagents: [[0, 7]]\ngoals: [[1, 1]]\n", "outside the 5x5 grid"),
    ("float.yaml", "size: 5\nagents: [[0, 0.5]]\ngoals: [[1, 1]]\n", "non-integer"),
    ("type.yaml", "size: five\nagents: [[0, 0]]\ngoals: [[1, 1]]\n", "'size' must be an integer"),
    ("empty.yaml", "", "expected a mapping"),
    ("noagents.yaml", "size: 5\nagents: []\ngoals: []\n", "no agents"),
    ("huge.yaml", "size: 100000000\nagents: [[0, 0]]\ngoals: [[1, 1]]\n", "'size' must be between"),
    ("broken.yaml", "size: [\n", "invalid YAML"),
    ("broken.json", "{", "invalid JSON"),
]


@pytest.mark.parametrize(("name", "text", "message"), BAD_FILES, ids=[b[0] for b in BAD_FILES])
@pytest.mark.parametrize("command", [["solve"], ["simulate", "--strategy", "greedy"]])
def test_bad_files_one_line_exit_2(write_file: Callable[[str, str], Path], capsys: pytest.CaptureFixture[str],
                                   command: list[str], name: str, text: str, message: str) -> None:
    path = write_file(name, text)
    code, out, err = run_main([*command, str(path)], capsys)
    line = one_line_error(code, err)
    assert str(path) in line and message in line and out == ""


BAD_ARGS = [
    ["solve", "/no/such/file.yaml"],
    ["solve"],
    ["solve", "--solver", "nope", "x.yaml"],
    ["simulate", "--strategy", "nope", "x.yaml"],
    ["simulate", "--strategy", "optimal", "--information", "restricted", "x.yaml"],
    ["bench", "--agents", "x"],
    ["bench", "--agents", "6..2", "--worlds", "1"],
    ["bench", "--strategies", "greedy,nope"],
    ["bench", "--strategies", "greedy,random,greedy"],
    ["bench", "--worlds", "0"],
    ["generate", "--count", "2"],
    ["generate", "--size", "3", "--agents", "5", "--out", "somewhere"],
    ["nosuchcommand"],
    ["generate", "--count", "1", "--out", "/proc/not-writable"],
    ["bench", "--worlds", "2", "--workers", "1", "--out", "/proc/not-writable"],
    ["simulate", "--strategy", "greedy", "--max-steps", "0", "x.yaml"],
    ["bench", "--density", "0.9", "--worlds", "2"],  # no reachable world: GenerationError in a worker
]


@pytest.mark.parametrize("args", BAD_ARGS, ids=[" ".join(a) for a in BAD_ARGS])
def test_bad_arguments_one_line_exit_2(args: list[str], capsys: pytest.CaptureFixture[str], tmp_path: Path,
                                       monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    code, _, err = run_main(args, capsys)
    one_line_error(code, err)


def test_brute_force_limit(write_file: Callable[[str, str], Path], capsys: pytest.CaptureFixture[str]) -> None:
    cells = [[0, c] for c in range(9)] + [[2, c] for c in range(9)]
    f = write_file("nine.json", json.dumps({"size": 9, "agents": cells[:9], "goals": cells[9:]}))
    code, _, err = run_main(["solve", "--solver", "brute-force", str(f)], capsys)
    assert "limited to 8 agents" in one_line_error(code, err)


@pytest.mark.parametrize(
    ("args", "text", "message"),
    [
        (["solve"], "size: 5\nagents: [[0, 0], [0, 0]]\ngoals: [[1, 1], [2, 2]]\n", "used twice"),
        (["simulate", "--strategy", "greedy"], "size: 5\nagents: [[0, 0]]\n", "missing key 'goals'"),
        (["solve"], None, "no such file"),
    ],
)
def test_console_script(write_file: Callable[[str, str], Path], tmp_path: Path, args: list[str],
                        text: str | None, message: str) -> None:
    path = write_file("bad.yaml", text) if text is not None else tmp_path / "absent.yaml"
    proc = subprocess.run([str(SCRIPT), *args, str(path)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and proc.stdout == ""
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"error: {path}: ") and message in lines[0]


def test_generator_error_names_the_problem(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    code, _, err = run_main(["generate", "--agents", "9..3", "--count", "1", "--out", str(tmp_path)], capsys)
    assert "agents range must satisfy" in one_line_error(code, err)
