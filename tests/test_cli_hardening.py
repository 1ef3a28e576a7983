"""CLI hardening (issue 21): output paths, numeric options and errors decided before any work.

Grouped by cause, one table per family:

* **output paths**: every command that writes refuses an empty path, a device (``/dev/null``,
  ``/dev/full``), a path under ``/proc`` or ``/sys``, a path below a regular file and a folder
  where a file belongs (and the reverse) with one ``error:`` line and exit 2, before any work,
  and writes nothing: the folders involved hash the same before and after, and the devices are
  still devices. As root, a small tmpfs adds the read-only and full-disk cases;
* **numbers**: every numeric option has a range that click checks (both ends, finite floats),
  generated for strategy options from the one table the spec reads (:data:`goalassign.vocab.STRATEGY_OPTIONS`);
  a hypothesis fuzz checks that click and the spec accept exactly the same values;
* **errors before work**: ``simulate A B`` prints nothing of A when B is refused; a file name with
  a newline stays on the one error line.
"""

from __future__ import annotations

import hashlib
import math
import os
import stat
import subprocess
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import click
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import test_store_faults
from clihelp import run_main
from goalassign import vocab
from goalassign.cli import cli

GOOD = "size: 6\nagents: [[0, 0], [5, 5]]\ngoals: [[0, 5], [5, 0]]\nobstacles: [[2, 2]]\n"
EVENTS = GOOD + "events:\n  - {t: 2, block: [3, 3]}\n"
MAP = "type octile\nheight 4\nwidth 4\nmap\n....\n....\n....\n....\n"
SCEN = "version 1\n0\tm.map\t4\t4\t0\t0\t3\t3\t6\n"
EXPERIMENT = "worlds: {preset: paper, count: 2, seed: 0}\nstrategies:\n  - {name: greedy, policy: greedy}\n"


def one_line_error(code: int, out: str, err: str, *needles: str) -> str:
    """Exit 2, nothing on stdout, exactly one ``error:`` line on stderr and no traceback; that line."""
    assert code == 2, (code, err[-2000:])
    assert "Traceback" not in err and out == "", (out[-500:], err[-2000:])
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), err[-2000:]
    for n in needles:
        assert n in lines[0], lines[0]
    return lines[0]


def digest(*folders: Path) -> dict[str, str]:
    """Every path below ``folders`` with its content hash (folders hash as '/'): any write shows."""
    out: dict[str, str] = {}
    for folder in folders:
        for p in sorted(folder.rglob("*")):
            out[str(p)] = "/" if p.is_dir() else hashlib.sha256(p.read_bytes()).hexdigest()
    return out


@pytest.fixture(scope="module")
def inputs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A world, a world with events, a MovingAI pair, an experiment file and a results store of 2 worlds."""
    from goalassign.experiment import run_experiment

    tmp = tmp_path_factory.mktemp("inputs")
    files = {"world": tmp / "w.yaml", "events": tmp / "ev.yaml", "map": tmp / "m.map", "scen": tmp / "m.scen",
             "exp": tmp / "exp.yaml"}
    for key, text in (("world", GOOD), ("events", EVENTS), ("map", MAP), ("scen", SCEN), ("exp", EXPERIMENT)):
        files[key].write_text(text)
    summary = run_experiment(files["exp"], out=tmp / "runs", workers=1, executor="inline", log=lambda _: None)
    assert not summary.errors
    return {**files, "runs": tmp / "runs", "dir": tmp}


# ------------------------------------------------------------------ output paths

#: Commands that write one file: (argv with {P} for the path, the suffix a good path would have).
FILE_OUTPUTS = {
    "render": (["render", "{world}", "--out", "{P}"], ".png"),
    "replay": (["replay", "{runs}", "--world", "w00000", "--strategy", "greedy", "--out", "{P}"], ".html"),
    "convert": (["convert", "{map}", "{scen}", "--agents", "1", "--out", "{P}"], ".yaml"),
    "simulate --cache": (["simulate", "{world}", "--strategy", "greedy", "--cache", "{P}"], ".sqlite"),
}
#: Commands that write into a folder.
FOLDER_OUTPUTS = {
    "export --to": ["export", "{runs}", "--to", "{P}"],
    "simulate --records": ["simulate", "{world}", "--strategy", "greedy", "--records", "{P}"],
    "generate --out": ["generate", "--count", "2", "--out", "{P}"],
    "bench --out": ["bench", "--worlds", "2", "--workers", "1", "--strategies", "greedy", "--out", "{P}"],
    "run --out": ["run", "{exp}", "--no-report", "--workers", "1", "--out", "{P}"],
}
#: Bad output paths: (name, path with {tmp} for the case's folder, a piece of the error line).
BAD_PATHS = [
    ("empty", "", "empty"),
    ("dev-null", "/dev/null", "not a regular file or folder"),
    ("dev-full", "/dev/full", "not a regular file or folder"),
    ("proc", "/proc/goalassign-out/x", "/proc"),
    ("sys", "/sys/goalassign-out", "/sys"),
    ("under-a-file", "{tmp}/a-file/x", "a parent path is a file"),
]


def _argv(template: list[str], inputs: dict[str, Path], path: str) -> list[str]:
    return [a.replace("{P}", path).format(**{k: str(v) for k, v in inputs.items()}) if "{" in a else a
            for a in template]


def _bad_output(argv: list[str], tmp: Path, inputs: dict[str, Path], capsys: pytest.CaptureFixture[str],
                *needles: str) -> None:
    """``argv`` is refused in one line that says one of ``needles``, writes nothing anywhere it could, and
    leaves the devices as they were."""
    devices = {d: os.stat(d).st_rdev for d in ("/dev/null", "/dev/full")}
    before = digest(tmp, inputs["dir"])
    line = one_line_error(*run_main(argv, capsys))
    assert any(n in line for n in needles), line
    assert digest(tmp, inputs["dir"]) == before
    for d, rdev in devices.items():
        st_ = os.stat(d)
        assert stat.S_ISCHR(st_.st_mode) and st_.st_rdev == rdev, d


@pytest.mark.parametrize(("name", "path", "needle"), BAD_PATHS, ids=[b[0] for b in BAD_PATHS])
@pytest.mark.parametrize("command", [*FILE_OUTPUTS, *FOLDER_OUTPUTS])
def test_bad_output_path_is_one_line_and_writes_nothing(command: str, name: str, path: str, needle: str,
                                                        inputs: dict[str, Path], tmp_path: Path,
                                                        capsys: pytest.CaptureFixture[str],
                                                        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)  # an empty path must not mean the current folder: nothing lands here
    (tmp_path / "a-file").write_text("x")
    if command in FILE_OUTPUTS:
        template, suffix = FILE_OUTPUTS[command]
        path = path + suffix if path.startswith("{tmp}") else path
        if command == "convert" and name in ("proc", "sys", "under-a-file"):
            needle = "cannot write"  # convert (cli/maps.py) is refused by its writer, after loading
    else:
        template = FOLDER_OUTPUTS[command]
    argv = _argv(template, inputs, path.replace("{tmp}", str(tmp_path)))
    _bad_output(argv, tmp_path, inputs, capsys, needle)


@pytest.mark.parametrize("command", list(FILE_OUTPUTS))
def test_a_folder_is_not_an_output_file(command: str, inputs: dict[str, Path], tmp_path: Path,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "folder").mkdir()
    argv = _argv(FILE_OUTPUTS[command][0], inputs, str(tmp_path / "folder"))
    _bad_output(argv, tmp_path, inputs, capsys, "is a folder", "is a directory")


@pytest.mark.parametrize("command", list(FOLDER_OUTPUTS))
def test_a_file_is_not_an_output_folder(command: str, inputs: dict[str, Path], tmp_path: Path,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "a-file").write_text("x")
    argv = _argv(FOLDER_OUTPUTS[command], inputs, str(tmp_path / "a-file"))
    _bad_output(argv, tmp_path, inputs, capsys, "is a file")


EMPTY_OPTIONS = [
    (["simulate", "{world}", "--strategy", "llm", "--template", ""], "template"),
    (["simulate", "{world}", "--strategy", "llm", "--base-url", ""], "base-url"),
    (["simulate", "{world}", "--strategy", "llm", "--model", ""], "model"),
    (["simulate", "{world}", "--strategy", "llm", "--api-key-env", ""], "api-key-env"),
    (["simulate", "{world}", "--strategy", "llm", "--model-path", ""], "model_path"),
]


@pytest.mark.parametrize(("argv", "needle"), EMPTY_OPTIONS, ids=[a[0][-2] for a in EMPTY_OPTIONS])
def test_empty_option_is_refused_not_the_default(argv: list[str], needle: str, inputs: dict[str, Path],
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    one_line_error(*run_main(_argv(argv, inputs, ""), capsys), needle, "empty")


@pytest.mark.parametrize(("key", "value"), [("out", "''"), ("llm_cache", "''"), ("out", "' '")])
def test_empty_path_in_an_experiment_file(key: str, value: str, inputs: dict[str, Path], tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str],
                                          monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    exp = tmp_path / "e.yaml"
    exp.write_text(EXPERIMENT + f"{key}: {value}\n")
    before = digest(tmp_path)
    one_line_error(*run_main(["run", str(exp), "--no-report"], capsys), key, "empty")
    assert digest(tmp_path) == before


def test_run_checks_the_file_out_before_work(inputs: dict[str, Path], tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    exp = tmp_path / "e.yaml"
    exp.write_text(EXPERIMENT + "out: /proc/goalassign-run\n")
    one_line_error(*run_main(["run", str(exp), "--no-report"], capsys), "/proc")


#: The 1 MiB tmpfs of the store tests (root only): the read-only and full-disk cases mount one of their own.
tmpfs = test_store_faults.tmpfs


def _fill(mnt: Path) -> None:
    """Fill the file system ``mnt`` up to its last byte."""
    fd = os.open(mnt / "filler", os.O_WRONLY | os.O_CREAT)
    try:
        while os.write(fd, b"\0" * 4096):
            pass
    except OSError:
        pass
    finally:
        os.close(fd)


@pytest.mark.parametrize("state", ["read-only", "full"])
@pytest.mark.parametrize("command", [*FILE_OUTPUTS, *FOLDER_OUTPUTS])
def test_read_only_or_full_file_system(command: str, state: str, tmpfs: Path, inputs: dict[str, Path],
                                       capsys: pytest.CaptureFixture[str]) -> None:
    if state == "full":
        _fill(tmpfs)
    else:
        subprocess.run(["mount", "-o", "remount,ro", str(tmpfs)], check=True)
    path = tmpfs / "new" / "out"
    if command in FILE_OUTPUTS:
        template, suffix = FILE_OUTPUTS[command]
        argv = _argv(template, inputs, str(path) + suffix)
    else:
        argv = _argv(FOLDER_OUTPUTS[command], inputs, str(path))
    why = "read-only file system" if state == "read-only" else "no space left"
    # convert (cli/maps.py) does not check first: its writer finds no folder to write in
    _bad_output(argv, tmpfs, inputs, capsys, why, *(["no such folder"] if command == "convert" else []))


def test_disk_full_while_writing_leaves_no_half_written_file(tmpfs: Path, inputs: dict[str, Path],
                                                            capsys: pytest.CaptureFixture[str]) -> None:
    """There is room when the command starts, not for the whole file: one line, no partial file left."""
    vfs = os.statvfs(tmpfs)
    with (tmpfs / "filler").open("wb") as fh:
        fh.write(b"\0" * (vfs.f_bavail * vfs.f_frsize - 8 * 1024))  # leave 8 KiB: less than a 4096-pixel PNG
    before = digest(tmpfs)
    out = tmpfs / "big.png"
    one_line_error(*run_main(["render", str(inputs["world"]), "--out", str(out), "--size", "4096"], capsys),
                   "no space left")
    assert digest(tmpfs) == before


# ------------------------------------------------------------------ numbers

BIG = str(10**20)
BAD_NUMBERS = [
    ["generate", "--seed", "-1", "--out", "w"],
    ["generate", "--count", BIG, "--out", "w"],
    ["generate", "--size", BIG, "--out", "w"],
    ["generate", "--density", "nan", "--out", "w"],
    ["generate", "--agents", BIG, "--count", "1", "--out", "w"],
    ["bench", "--seed", "-1"],
    ["bench", "--worlds", BIG],
    ["bench", "--workers", BIG],
    ["run", "x.yaml", "--workers", BIG],
    ["report", "runs", "--boot", BIG],
    ["replay", "runs", "--world", "w", "--strategy", "s", "--out", "r.gif", "--fps", "nan"],
    ["replay", "runs", "--world", "w", "--strategy", "s", "--out", "r.gif", "--fps", "inf"],
    ["replay", "runs", "--world", "w", "--strategy", "s", "--out", "r.gif", "--trial", BIG],
    ["render", "w.yaml", "--out", "x.png", "--size", BIG],
    ["simulate", "w.yaml", "--strategy", "greedy", "--seed", BIG],
    ["simulate", "w.yaml", "--strategy", "greedy", "--max-steps", BIG],
    ["simulate", "w.yaml", "--strategy", "greedy", "--agents", BIG],
    ["simulate", "w.yaml", "--strategy", "greedy", "--stream-goals", "5", "--stream-rate", "inf"],
    ["simulate", "w.yaml", "--strategy", "llm", "--max-retries", "1000000"],
    ["simulate", "w.yaml", "--strategy", "llm", "--timeout", "inf"],
    ["simulate", "w.yaml", "--strategy", "llm", "--timeout", "nan"],
    ["simulate", "w.yaml", "--strategy", "llm", "--timeout", "0"],
    ["simulate", "w.yaml", "--strategy", "llm", "--temperature", "nan"],
    ["simulate", "w.yaml", "--strategy", "llm", "--llm-seed", "-1"],
    ["simulate", "w.yaml", "--strategy", "llm", "--n-ctx", BIG],
    ["simulate", "w.yaml", "--strategy", "llm", "--max-tokens", BIG],
    ["simulate", "w.yaml", "--strategy", "llm", "--concurrency", "100001"],
]


@pytest.mark.parametrize("argv", BAD_NUMBERS, ids=[" ".join(a[:1] + a[-2:]) for a in BAD_NUMBERS])
def test_number_out_of_range_is_one_line(argv: list[str], capsys: pytest.CaptureFixture[str], tmp_path: Path,
                                         monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    one_line_error(*run_main(argv, capsys))
    assert not list(tmp_path.iterdir())


def _commands(group: click.Group, prefix: str = "") -> Iterator[tuple[str, click.Command]]:
    for name, cmd in sorted(group.commands.items()):
        if isinstance(cmd, click.Group):
            yield from _commands(cmd, f"{prefix}{name} ")
        else:
            yield f"{prefix}{name}", cmd


def _unbounded(cmd: click.Command) -> list[str]:
    """The numeric options of ``cmd`` without a range on both ends (or that let nan and inf through)."""
    from goalassign.cli.options import FiniteFloatRange

    bad = []
    for p in cmd.params:
        t = p.type
        if isinstance(t, click.types._NumberRangeBase):
            if t.min is None or t.max is None or (isinstance(t, click.FloatRange)
                                                  and not isinstance(t, FiniteFloatRange)):
                bad.append(p.name or "?")
        elif isinstance(t, (click.types.IntParamType, click.types.FloatParamType)):
            bad.append(p.name or "?")
    return bad


@pytest.mark.parametrize("name", [n for n, _ in _commands(cli)])
def test_every_numeric_option_has_a_checked_range(name: str) -> None:
    cmd = dict(_commands(cli))[name]
    assert _unbounded(cmd) == []
    ctx = click.Context(cmd)
    for p in cmd.params:  # and the help states the range
        if isinstance(p.type, click.types._NumberRangeBase):
            record = p.get_help_record(ctx)
            assert record is not None and ("<=" in record[1] or "<x" in record[1]), (p.name, record)


def test_workers_are_capped_at_the_cores_and_the_work(capsys: pytest.CaptureFixture[str],
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    import goalassign.bench as bench
    from goalassign.generate import GenerationError

    seen: list[int | None] = []

    def run_bench(*args: Any, workers: int | None = None, **kw: Any) -> Any:
        seen.append(workers)
        raise GenerationError("stop here")  # reported as one line: the cap is what is checked

    monkeypatch.setattr(bench, "run_bench", run_bench)
    for asked, worlds in ((1000, 3), (1000, 100), (1, 100), (None, 1)):
        code, _, _ = run_main(["bench", "--worlds", str(worlds), *(["--workers", str(asked)] if asked else [])], capsys)
        assert code == 2
    cores = os.cpu_count() or 1
    assert seen == [min(3, cores), min(100, cores), 1, 1]  # the default (all cores, at most 8) too


def test_run_workers_are_capped_at_the_cores_and_the_episodes(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                              monkeypatch: pytest.MonkeyPatch) -> None:
    import goalassign.experiment as experiment
    from goalassign.errors import InputError

    seen: list[tuple[int | None, str]] = []

    def run_experiment(*args: Any, workers: int | None = None, executor: str = "process", **kw: Any) -> Any:
        seen.append((workers, executor))
        raise InputError("stop here")

    monkeypatch.setattr(experiment, "run_experiment", run_experiment)
    exp = tmp_path / "e.yaml"  # 2 worlds x 1 trial x 1 strategy: 2 episodes
    exp.write_text(EXPERIMENT + f"out: {tmp_path / 'runs'}\n")
    for executor in ("process", "ray"):
        code, _, _ = run_main(["run", str(exp), "--workers", "1000", "--executor", executor], capsys)
        assert code == 2
    assert seen == [(min(2, os.cpu_count() or 1), "process"), (1000, "ray")]  # a Ray cluster counts its own CPUs


# --- one table for the spec and the CLI


def _spec_options() -> list[str]:
    return [n for n, o in vocab.STRATEGY_OPTIONS.items() if o.cli != ""]


@pytest.mark.parametrize("name", _spec_options())
def test_cli_option_and_spec_field_say_the_same(name: str) -> None:
    """The click option of every spec field has the field's help, default, choices and bounds."""
    from goalassign.spec import StrategySpec

    field = StrategySpec.model_fields[name]
    param = next(p for p in cli.commands["simulate"].params if p.name == name)
    assert isinstance(param, click.Option)
    assert param.help == field.description == vocab.STRATEGY_OPTIONS[name].described()
    assert param.default == field.default
    schema = StrategySpec.model_json_schema()["properties"][name]
    if isinstance(param.type, click.Choice):
        enum = schema.get("enum") or next(a["enum"] for a in schema["anyOf"] if "enum" in a)
        assert tuple(param.type.choices) == tuple(enum)
    if isinstance(param.type, click.types._NumberRangeBase):
        num = schema if "anyOf" not in schema else next(a for a in schema["anyOf"] if a.get("type") != "null")
        lo = num.get("minimum", num.get("exclusiveMinimum"))
        assert (param.type.min, param.type.max) == (lo, num.get("maximum"))
        assert param.type.min_open == ("exclusiveMinimum" in num)


#: A spec that takes option ``name`` (the others need a policy or protocol to apply).
def _base(name: str) -> dict[str, Any]:
    if vocab.STRATEGY_OPTIONS[name].group == "llm":
        return {"policy": "llm"}
    return {"policy": "greedy", **({"protocol": "negotiate"} if name in ("rounds", "message_tokens") else {}),
            **({"stream_goals": 5} if name == "stream_rate" else {}),
            **({"horizon": 5, "reassign": "until-pickup"} if name == "switch_penalty" else {})}


NUMERIC = [n for n in _spec_options() if vocab.STRATEGY_OPTIONS[n].kind in ("int", "float")]
VALUES = st.one_of(st.integers(-(2**70), 2**70), st.floats(allow_nan=True, allow_infinity=True),
                   st.sampled_from([0, 1, 2, 15, 16, 100, 512, 4096, 10_000, 100_000, 2**63 - 1, 2**63, -1]))


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(name=st.sampled_from(NUMERIC), value=VALUES)
def test_fuzz_click_and_spec_accept_the_same_numbers(name: str, value: int | float) -> None:
    """For every numeric strategy option, click accepts a number exactly when the spec does, and what
    either accepts is finite and inside the documented bounds."""
    from pydantic import ValidationError

    from goalassign.spec import StrategySpec

    info = vocab.STRATEGY_OPTIONS[name]
    if info.kind == "int" and isinstance(value, float):
        value = int(value) if math.isfinite(value) else 0
    if name == "max_tokens" and 0 < value < 16:
        return  # the spec's own rule (0 or at least 16), not a bound
    param = next(p for p in cli.commands["simulate"].params if p.name == name)
    try:
        parsed = param.type.convert(repr(value) if isinstance(value, float) else str(value), param, None)
        by_click = True
    except click.BadParameter:
        by_click = False
    try:
        StrategySpec(**_base(name), **{name: value})
        by_spec = True
    except ValidationError:
        by_spec = False
    assert by_click == by_spec, (name, value)
    if by_click:
        assert math.isfinite(parsed)
        assert info.ge is None or parsed >= info.ge
        assert info.gt is None or parsed > info.gt
        assert info.le is None or parsed <= info.le


OPTION_TEXT = st.one_of(st.integers(-(2**70), 2**70).map(str), st.floats().map(repr),
                        st.sampled_from(["nan", "inf", "-inf", "1e400", "0x10", "", " 1", "1_0", "١"]),
                        st.text(max_size=6))


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(command=st.sampled_from(["generate", "bench", "simulate", "report", "replay", "render", "run"]),
       data=st.data())
def test_fuzz_numeric_options_parse_or_fail_in_click(command: str, data: st.DataObject) -> None:
    """Any text for any numeric option of a command either parses to a finite number inside its range or
    is click's usage error (one line through goalassign.cli.main): never another exception."""
    cmd = cli.commands[command]
    numeric = [p for p in cmd.params if isinstance(p.type, (click.types._NumberRangeBase, click.types.IntParamType,
                                                             click.types.FloatParamType))]
    param = data.draw(st.sampled_from(numeric))
    text = data.draw(OPTION_TEXT)
    try:
        value = param.type.convert(text, param, None)
    except click.BadParameter:
        return
    assert math.isfinite(value)
    t = param.type
    assert isinstance(t, click.types._NumberRangeBase)
    assert (t.min is None or value >= t.min) and (t.max is None or value <= t.max)


# ------------------------------------------------------------------ errors decided before work


def test_simulate_prints_nothing_before_a_later_files_error(inputs: dict[str, Path],
                                                            capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["simulate", "--strategy", "greedy", "--execution", "static", str(inputs["world"]), str(inputs["events"])]
    one_line_error(*run_main(argv, capsys), str(inputs["events"]), "events", "reference")
    code, out, _ = run_main(argv[:-1], capsys)  # the first file alone runs
    assert code == 0 and "makespan" in out


def test_solve_checks_every_file_before_the_first_answer(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                         inputs: dict[str, Path]) -> None:
    nine = tmp_path / "nine.yaml"
    nine.write_text("size: 9\nagents: [" + ", ".join(f"[0, {c}]" for c in range(9)) + "]\ngoals: ["
                    + ", ".join(f"[2, {c}]" for c in range(9)) + "]\n")
    argv = ["solve", "--solver", "brute-force", str(inputs["world"]), str(nine)]
    one_line_error(*run_main(argv, capsys), str(nine), "limited to 8 agents")


@pytest.mark.parametrize("char", ["\n", "\r", "\t", "\x1b", "\u2028"])
def test_a_control_character_in_a_file_name_stays_on_the_error_line(char: str, tmp_path: Path,
                                                                    capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / f"a{char}b.yaml"
    bad.write_text("size: 5\nagents: [[0, 0]]\n")
    line = one_line_error(*run_main(["solve", str(bad)], capsys), "missing key 'goals'")
    assert char not in line and f"a{char.encode('unicode_escape').decode()}b.yaml" in line
    missing = tmp_path / f"no{char}such.yaml"  # an error of click's own (a folder that does not exist)
    line = one_line_error(*run_main(["bench", "--dir", str(missing)], capsys))
    assert f"no{char.encode('unicode_escape').decode()}such.yaml" in line
    one_line_error(*run_main(["solve", str(missing)], capsys), "no such file")


def test_classical_simulate_json_has_what_its_help_says(inputs: dict[str, Path],
                                                        capsys: pytest.CaptureFixture[str]) -> None:
    """Status counts are in every strategy's line (a classical ranking is always ok: status_ok counts the
    agents' rankings, one per agent for a policy that ranks once); the model-call counts are an LLM
    strategy's only."""
    import json

    code, out, _ = run_main(["simulate", "--strategy", "optimal", "--json", str(inputs["world"])], capsys)
    rec = json.loads(out)
    assert code == 0 and rec["status_ok"] == rec["agents"] == 2 and rec["status_fallback"] == rec["status_repaired"] == 0
    assert not {"calls", "cache_hits", "prompt_tokens", "cost_usd"} & set(rec)
    help_text = " ".join((cli.commands["simulate"].help or "").split())
    assert "every ranking of a classical policy is ok" in help_text and "LLM strategies add calls" in help_text
