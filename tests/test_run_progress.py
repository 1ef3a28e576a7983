"""The run's progress line counts LLM calls as they happen, not only when an episode ends (issue 21, item 7).

A scripted OpenAI-compatible server on 127.0.0.1 holds one request until the test lets it go: while
the only episode is still running, the plain progress line must already show the calls answered so far.
"""

from __future__ import annotations

import json
import pickle
import threading
import time
from http.server import BaseHTTPRequestHandler
from pathlib import Path
from typing import Any

import pytest

from fakeopenai import ScriptedServer, completion, letters_of, send
from goalassign.experiment import runner
from goalassign.runtime import CallCounter, Runtime

pytest.importorskip("goalassign.policies.llm")


class HoldingServer(ScriptedServer):
    """Answers a ranking in letter order; request number ``hold_at`` waits until :attr:`gate` is set."""

    def __init__(self, hold_at: int) -> None:
        self.hold_at = hold_at
        self.requests = 0
        self.held = threading.Event()
        self.gate = threading.Event()
        super().__init__()

    def answer(self, handler: BaseHTTPRequestHandler, body: dict[str, Any], text: str) -> None:
        with self.lock:
            self.requests += 1
            n = self.requests
        if n == self.hold_at:
            self.held.set()
            self.gate.wait(120)
        letters = letters_of(body, default="ABCDEF")
        answer = {"reasoning": "nearest first", "explanation": "nearest first", "ranking": letters}
        send(handler, 200, completion(json.dumps(answer), body.get("model", "fake"), 40, 10))


def _experiment(tmp: Path, url: str) -> Path:
    p = tmp / "llm.yaml"
    p.write_text(f"""
worlds: {{preset: paper, count: 1, seed: 2}}
strategies:
  - {{name: fake-every, policy: llm, backend: openai, base_url: "{url}", model: fake-model,
     ranking: every-step, image: false, concurrency: 1}}
llm_concurrency: 1
out: {tmp / "out"}
""")
    return p


def _wait_for(capsys: pytest.CaptureFixture[str], text: str, seen: list[str], deadline_s: float = 120) -> bool:
    """Collect stderr until ``text`` appears in it (or the deadline passes: then False)."""
    end = time.monotonic() + deadline_s
    while time.monotonic() < end:
        seen.append(capsys.readouterr().err)
        if text in "".join(seen):
            return True
        time.sleep(0.05)
    return False


def test_progress_line_shows_calls_before_the_episode_ends(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                           monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(runner._Progress, "LINE_EVERY", 0.0)  # a line at every idle poll
    monkeypatch.setenv("NO_PROXY", "127.0.0.1")
    srv = HoldingServer(hold_at=3)
    result: dict[str, Any] = {}

    def go() -> None:
        try:
            result["summary"] = runner.run_experiment(_experiment(tmp_path, srv.url), workers=1, progress=None,
                                                      log=lambda _m: None)
        except BaseException as exc:  # surfaced by the asserts below
            result["error"] = exc

    thread = threading.Thread(target=go, daemon=True)
    try:
        thread.start()
        assert srv.held.wait(120), result
        seen: list[str] = []
        # Two calls answered, the third held: the episode has not ended, and the line says 2 calls.
        assert _wait_for(capsys, "progress: 0/1 episodes, 2 LLM calls", seen), "".join(seen)
    finally:
        srv.gate.set()
        thread.join(120)
        srv.close()
    assert "error" not in result, result
    assert result["summary"].written == 1
    out = "".join(seen) + capsys.readouterr().err
    final = [line for line in out.splitlines() if line.startswith("progress: 1/1 episodes")][-1]
    # At the end, the live count and the episode's stats agree: every request once, none counted twice.
    assert f", {srv.requests} LLM calls," in final


def test_call_counter_counts_each_model_call_once_and_pickles_fresh(tmp_path: Path) -> None:
    from goalassign import StrategySpec, generate, run_strategy

    srv = HoldingServer(hold_at=0)
    counter = CallCounter()
    try:
        spec = StrategySpec(policy="llm", backend="openai", base_url=srv.url, model="fake", image=False,
                            ranking="every-step", concurrency=2)
        world = generate("paper", count=1, seed=4).scenarios[0]
        cache = tmp_path / "cache.sqlite"
        first = run_strategy(world, spec, runtime=Runtime(cache_path=cache, calls=counter))
        assert first.stats["calls"] == counter.value == srv.requests > 0
        again = run_strategy(world, spec, runtime=Runtime(cache_path=cache, calls=counter))
        assert again.stats["cache_hits"] > 0 and again.stats["calls"] == 0  # cache hits are not calls
        assert counter.value == srv.requests == first.stats["calls"]
    finally:
        srv.close()
    copy = pickle.loads(pickle.dumps(Runtime(calls=counter)))  # a Ray task's copy counts on its own
    assert copy.calls is not None and copy.calls.value == 0 and counter.value > 0
    assert Runtime(calls=counter) == Runtime()  # not part of a runtime's identity


def test_terminal_progress_prints_calls_on_a_terminal_only(capsys: pytest.CaptureFixture[str],
                                                           monkeypatch: pytest.MonkeyPatch) -> None:
    import sys

    from goalassign.runtime import terminal_progress

    assert terminal_progress() is None  # captured stderr is no terminal: simulate's output stays as it was
    monkeypatch.setattr(sys.stderr, "isatty", lambda: True)
    every = terminal_progress(every_s=0.0)
    assert every is not None
    every.add()
    every.add()
    lines = capsys.readouterr().err.splitlines()
    assert [line.split(",")[0] for line in lines] == ["llm: 1 model call", "llm: 2 model calls"]
    rare = terminal_progress(every_s=3600.0)  # the first call always shows, then at most one line an hour
    assert rare is not None
    for _ in range(5):
        rare.add()
    assert [line.split(",")[0] for line in capsys.readouterr().err.splitlines()] == ["llm: 1 model call"]
    assert rare.value == 5
