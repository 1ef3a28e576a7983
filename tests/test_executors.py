"""Executors behind one interface: inline, threads, a process pool and Ray run the same tasks the same way;
stop() ends a process pool's running workers; LLM episodes run as Ray tasks."""

from __future__ import annotations

import multiprocessing
import os
import sqlite3
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from goalassign.experiment.executors import (
    Done,
    Executor,
    InlineExecutor,
    Lost,
    ProcessExecutor,
    ThreadExecutor,
    drive,
)


def square(x: int) -> int:
    if x < 0:
        raise ValueError(f"negative {x}")
    return x * x


def sleep_forever(path: str) -> int:
    Path(path).write_text(str(os.getpid()))
    time.sleep(3600)
    return 0


def _run_all(ex: Executor, args: list[int]) -> dict[int, Done | Lost]:
    got: dict[int, Done | Lost] = {}
    for i, a in enumerate(args):
        ex.submit(square, a, i)
    try:
        drive([ex], lambda item: got.__setitem__(item.tag, item), until=lambda: len(got) == len(args))
    finally:
        ex.stop()
    return got


@pytest.mark.parametrize("make", [InlineExecutor, lambda: ThreadExecutor(3), lambda: ProcessExecutor(2)],
                         ids=["inline", "threads", "process"])
def test_every_executor_returns_values_and_errors(make: Any) -> None:
    got = _run_all(make(), [3, -1, 5, 0, 7])
    assert {i: g.value for i, g in got.items() if isinstance(g, Done)} == {0: 9, 2: 25, 3: 0, 4: 49}
    lost = got[1]
    assert isinstance(lost, Lost) and isinstance(lost.error, ValueError) and lost.message == "ValueError: negative -1"


def test_stop_terminates_the_running_workers(tmp_path: Path) -> None:
    ex = ProcessExecutor(1)
    marker = tmp_path / "pid"
    ex.submit(sleep_forever, str(marker), 0)
    end = time.monotonic() + 60
    while not marker.exists() or not marker.read_text():
        assert time.monotonic() < end, "the worker never started"
        time.sleep(0.05)
    pid = int(marker.read_text())
    assert pid in {p.pid for p in multiprocessing.active_children()}
    ex.stop()
    while pid in {p.pid for p in multiprocessing.active_children()}:  # reaped once it has exited
        assert time.monotonic() < end, "the worker is still running after stop()"
        time.sleep(0.05)
    assert ex.poll(0.0) == []  # the abandoned task never reports


def test_inline_stop_runs_nothing_more() -> None:
    ex = InlineExecutor()
    for i in range(3):
        ex.submit(square, i, i)
    assert ex.poll(0.0) == [Done(0, 0)]
    ex.stop()
    assert ex.poll(0.0) == []


# ------------------------------------------------------------------------------------------ Ray


@pytest.fixture(scope="module")
def local_ray() -> Iterator[Any]:
    ray = pytest.importorskip("ray")
    if ray.is_initialized():  # another module's session-wide Ray (test_experiment_resume): share it
        yield ray
        return
    os.environ.setdefault("RAY_DEDUP_LOGS", "0")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
    yield ray
    ray.shutdown()


def test_ray_executor_returns_values_and_errors(local_ray: Any) -> None:
    from goalassign.experiment.executors import RayExecutor

    local_ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])  # workers need not import tests/
    got = _run_all(RayExecutor(2, limit=2), [3, -1, 5])
    assert isinstance(got[0], Done) and got[0].value == 9 and isinstance(got[2], Done) and got[2].value == 25
    assert isinstance(got[1], Lost) and "negative -1" in str(got[1].error)


def test_llm_episodes_run_as_ray_tasks(tmp_path: Path, local_ray: Any) -> None:
    sys.path.insert(0, str(Path(__file__).parent))
    pytest.importorskip("goalassign.policies.llm")
    from goalassign.experiment import run_experiment
    from goalassign.experiment.config import Experiment
    from test_experiment_llm import FakeOpenAI

    srv = FakeOpenAI()
    try:
        def exp(out: Path) -> Experiment:
            return Experiment.model_validate({
                "worlds": {"preset": "paper", "count": 3, "seed": 2},
                "strategies": [{"name": "greedy", "policy": "greedy"},
                               {"name": "fake", "policy": "llm", "backend": "openai", "base_url": srv.url,
                                "model": "fake-model", "ranking": "once", "image": False, "concurrency": 1}],
                "out": str(out), "llm_concurrency": 2, "llm_cache": str(out / "cache.sqlite")})

        threads = run_experiment(exp(tmp_path / "threads"), workers=2, executor="process", progress=False,
                                 log=lambda _m: None)
        before = srv.requests
        ray_run = run_experiment(exp(tmp_path / "ray"), workers=2, executor="ray", progress=False,
                                 log=lambda _m: None)
    finally:
        srv.close()
    assert threads.written == ray_run.written == 6 and not ray_run.errors
    assert srv.requests - before == before  # the Ray tasks called the model as often (own cache)

    def rows(out: Path) -> list[tuple[Any, ...]]:
        con = sqlite3.connect(out / "results.sqlite")
        try:
            eps = con.execute("SELECT world, strategy, makespan, arrivals, paths, steps FROM episodes "
                              "ORDER BY world, strategy").fetchall()
            calls = con.execute("SELECT world, t, agent, status, prompt_tokens FROM calls "
                                "ORDER BY world, t, agent").fetchall()
        finally:
            con.close()
        return [*eps, *calls]

    assert rows(tmp_path / "threads") == rows(tmp_path / "ray")
    assert (tmp_path / "ray" / "llm-records").is_dir()  # the Ray workers wrote the call records
