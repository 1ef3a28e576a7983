"""Resume after kill -9 and Ctrl-C, refusal of changed strategies, and the Ray executor."""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from goalassign.experiment import Store, load_experiment, run_experiment

CLASSICAL = """
worlds: {{preset: paper, count: {count}, seed: 3}}
strategies:
  - {{name: greedy, policy: greedy}}
  - {{name: random-sim, policy: random, execution: reference}}
  - {{name: optimal, policy: optimal}}
trials: {trials}
out: {out}
"""


def write_exp(tmp: Path, name: str, count: int, out: Path, trials: int = 1) -> Path:
    p = tmp / f"{name}.yaml"
    p.write_text(CLASSICAL.format(count=count, out=out, trials=trials))
    return p


def cli(*args: str, **kw: Any) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-c", "from goalassign.cli import main; main()", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kw)


def stored(out: Path) -> int:
    db = out / "results.sqlite"
    if not db.exists():
        return 0
    try:
        con = sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=1)
        try:
            return int(con.execute("SELECT COUNT(*) FROM episodes").fetchone()[0])
        finally:
            con.close()
    except sqlite3.OperationalError:
        return 0


def snapshot(out: Path) -> list[tuple[Any, ...]]:
    con = sqlite3.connect(out / "results.sqlite")
    rows = con.execute(
        "SELECT world, strategy, trial, seed, makespan, failed, collisions, static_makespan, optimal_makespan, "
        "arrivals, finished_on, paths FROM episodes ORDER BY world, strategy, trial").fetchall()
    con.close()
    return rows


def wait_for_episodes(proc: subprocess.Popen[str], out: Path, at_least: int, timeout: float = 60) -> int:
    end = time.time() + timeout
    while time.time() < end:
        n = stored(out)
        if n >= at_least:
            return n
        if proc.poll() is not None:
            pytest.fail(f"run ended before it was interrupted: {proc.stderr.read() if proc.stderr else ''}")
        time.sleep(0.05)
    pytest.fail("no episodes stored in time")


def _children(pid: int) -> list[int]:
    try:
        return [int(p) for p in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:
        return []


def _assert_gone(pids: list[int], timeout: float = 10) -> None:
    end = time.time() + timeout
    alive = list(pids)
    while alive and time.time() < end:
        alive = [p for p in alive if Path(f"/proc/{p}").exists() and "Z" not in _state(p)]
        time.sleep(0.1)
    assert not alive, f"orphaned worker processes: {alive}"


def _state(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return "Z"


@pytest.fixture(scope="module")
def reference_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[tuple[Any, ...]]]:
    """An uninterrupted run of the interruption experiment (the results to match)."""
    tmp = tmp_path_factory.mktemp("reference")
    out = tmp / "out"
    exp = write_exp(tmp, "ref", 600, out)
    summary = run_experiment(exp, workers=2, progress=False, log=lambda _m: None)
    assert summary.status == "finished" and summary.written == 1800
    return out, snapshot(out)


def test_kill_9_then_resume(tmp_path: Path, reference_run: tuple[Path, list[tuple[Any, ...]]]) -> None:
    out = tmp_path / "out"
    exp = write_exp(tmp_path, "kill", 600, out)
    proc = cli("run", str(exp), "--workers", "2", "--no-report")
    n = wait_for_episodes(proc, out, 50)
    workers = _children(proc.pid)
    assert workers or not sys.platform.startswith("linux")  # the process pool is running
    proc.kill()  # SIGKILL: no cleanup at all
    proc.wait(10)
    _assert_gone(workers)  # pool workers die with their driver
    partial = stored(out)
    assert n <= partial < 1800, "the run must really have been cut short"
    proc = cli("run", str(exp), "--workers", "2", "--no-report")
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    assert f"{partial} already stored" in err
    rows = snapshot(out)
    assert len(rows) == 1800
    assert len({r[:3] for r in rows}) == 1800  # no duplicates
    assert rows == reference_run[1]  # identical results
    # A third run has nothing to do.
    proc = cli("run", str(exp), "--no-report")
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 0 and "0 to run" in err
    assert len(snapshot(out)) == 1800


def test_sigint_stops_cleanly_then_resumes(tmp_path: Path, reference_run: tuple[Path, list[tuple[Any, ...]]]) -> None:
    out = tmp_path / "out"
    exp = write_exp(tmp_path, "int", 600, out)
    proc = cli("run", str(exp), "--workers", "2", "--no-report")
    wait_for_episodes(proc, out, 50)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 130, err
    assert "interrupted" in err and "Traceback" not in err
    kept = stored(out)
    assert 50 <= kept < 1800
    with Store(out, create=False) as store:
        assert store.runs()[-1]["status"] == "interrupted"
        assert store.runs()[-1]["episodes_written"] == kept
    proc = cli("run", str(exp), "--workers", "2", "--no-report")
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    assert snapshot(out) == reference_run[1]


def test_changed_strategy_is_refused(tmp_path: Path) -> None:
    out = tmp_path / "out"
    exp = write_exp(tmp_path, "a", 5, out)
    assert run_experiment(exp, workers=1, progress=False, log=lambda _m: None).written == 15
    changed = tmp_path / "b.yaml"
    changed.write_text(exp.read_text().replace("{name: greedy, policy: greedy}",
                                               "{name: greedy, policy: greedy, ranking: once}"))
    proc = cli("run", str(changed), "--no-report")
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ")
    assert "'greedy'" in lines[0] and "ranking" in lines[0] and "rename" in lines[0]
    assert len(snapshot(out)) == 15
    # Under a new name it is a new strategy, beside the old one.
    renamed = tmp_path / "c.yaml"
    renamed.write_text(exp.read_text().replace("{name: greedy, policy: greedy}",
                                               "{name: greedy-once, policy: greedy, ranking: once}"))
    assert run_experiment(renamed, workers=1, progress=False, log=lambda _m: None).written == 5


def test_other_worlds_in_the_same_folder_are_refused(tmp_path: Path) -> None:
    out = tmp_path / "out"
    exp = write_exp(tmp_path, "a", 3, out)
    run_experiment(exp, workers=1, progress=False, log=lambda _m: None)
    other = tmp_path / "b.yaml"
    other.write_text(exp.read_text().replace("seed: 3", "seed: 4"))
    proc = cli("run", str(other), "--no-report")
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 2 and "different world" in err


def test_trials_and_limits(tmp_path: Path) -> None:
    out = tmp_path / "out"
    exp = write_exp(tmp_path, "t", 4, out, trials=3)
    s = run_experiment(exp, workers=2, progress=False, log=lambda _m: None)
    assert s.written == 36
    with Store(out, create=False) as store:
        eps = store.episodes(strategy="random-sim")
    seeds = {(e.world, e.trial): e.seed for e in eps}
    assert len(set(seeds.values())) == 12  # every (world, trial) has its own policy seed


# ------------------------------------------------------------------------------------------ Ray


@pytest.fixture(scope="session")
def local_ray() -> Any:
    ray = pytest.importorskip("ray")
    os.environ.setdefault("RAY_DEDUP_LOGS", "0")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
    yield ray
    ray.shutdown()


def test_ray_matches_process_pool(tmp_path: Path, local_ray: Any) -> None:
    exp = load_experiment(write_exp(tmp_path, "r", 40, tmp_path / "unused", trials=2))
    a = run_experiment(exp, out=tmp_path / "pool", workers=2, executor="process", progress=False, log=lambda _m: None)
    b = run_experiment(exp, out=tmp_path / "ray", workers=2, executor="ray", progress=False, log=lambda _m: None)
    assert a.written == b.written == 240
    assert snapshot(tmp_path / "pool") == snapshot(tmp_path / "ray")
    with Store(tmp_path / "ray", create=False) as store:
        assert store.runs()[-1]["executor"] == "ray"
        assert json.loads(store.runs()[-1]["argv"]) is not None
