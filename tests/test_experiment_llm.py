"""LLM strategies in experiments: a fake OpenAI-compatible server of our own, kill -9, and the cache."""

from __future__ import annotations

import json
import os
import sqlite3
import subprocess
import sys
import time
from collections.abc import Iterator
from http.server import BaseHTTPRequestHandler
from pathlib import Path
from typing import Any

import pytest

from fakeopenai import ScriptedServer, completion, letters_of, send

pytest.importorskip("goalassign.policies.llm")


class FakeOpenAI(ScriptedServer):
    """Counts chat-completion requests and answers a valid JSON ranking (goals in letter order)."""

    def __init__(self, delay: float = 0.0) -> None:
        self.requests = 0
        self.delay = delay
        super().__init__()

    def answer(self, handler: BaseHTTPRequestHandler, body: dict[str, Any], text: str) -> None:
        with self.lock:
            self.requests += 1
        if self.delay:
            time.sleep(self.delay)
        letters = letters_of(body, default="ABCDEF")
        answer = {"reasoning": f"I take {letters[0]} first.", "explanation": "closest first",
                  "ranking": letters}
        send(handler, 200, completion(json.dumps(answer), body.get("model", "fake"), 50, 20))


@pytest.fixture()
def fake_server() -> Iterator[FakeOpenAI]:
    srv = FakeOpenAI(delay=0.1)
    yield srv
    srv.close()


def experiment(tmp: Path, url: str, out: Path) -> Path:
    p = tmp / "llm.yaml"
    p.write_text(f"""
worlds: {{preset: paper, count: 6, seed: 1}}
strategies:
  - {{name: greedy, policy: greedy}}
  - {{name: fake-once, policy: llm, backend: openai, base_url: "{url}", model: fake-model,
     ranking: once, image: false, concurrency: 1}}
llm_concurrency: 1
out: {out}
""")
    return p


def run_cli(*args: str, wait: bool = True) -> subprocess.Popen[str]:
    env = dict(os.environ, NO_PROXY="127.0.0.1,localhost", no_proxy="127.0.0.1,localhost")
    env.pop("OPENAI_API_KEY", None)
    proc = subprocess.Popen([sys.executable, "-c", "from goalassign.cli import main; main()", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    if wait:
        proc.communicate(timeout=300)
    return proc


def llm_episodes(out: Path) -> list[tuple[Any, ...]]:
    db = out / "results.sqlite"
    if not db.exists():
        return []
    try:
        con = sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=1)
        try:
            return con.execute(
                "SELECT world, makespan, failed, collisions, arrivals, paths, steps FROM episodes "
                "WHERE strategy='fake-once' ORDER BY world").fetchall()
        finally:
            con.close()
    except sqlite3.OperationalError:
        return []


def test_llm_run_killed_then_resumed_from_cache(tmp_path: Path, fake_server: FakeOpenAI) -> None:
    # An uninterrupted run: the number of requests a full run makes, and its results.
    full = tmp_path / "full"
    proc = run_cli("run", str(experiment(tmp_path, fake_server.url, full)), "--no-report")
    assert proc.returncode == 0, proc.stderr
    n_full = fake_server.requests
    reference = llm_episodes(full)
    assert len(reference) == 6 and n_full > 6
    steps = json.loads(reference[0][6])
    assert steps and steps[0]["rankings"] and "reasoning" in steps[0]  # stored for replay
    con = sqlite3.connect(full / "results.sqlite")
    n_calls = con.execute("SELECT COUNT(*) FROM calls WHERE strategy='fake-once'").fetchone()[0]
    model = con.execute("SELECT model_used FROM strategies WHERE name='fake-once'").fetchone()[0]
    con.close()
    assert n_calls == n_full and "fake-model" in model
    # The replay shows each agent's ranking and reasoning beside the grid.
    from goalassign.replay import write_replay

    page = write_replay(full, world=reference[0][0], strategy="fake-once", out=tmp_path / "r.html").read_text()
    assert "ranking A &gt;" in page or "ranking A >" in page
    assert "I take A first." in page

    # kill -9 in the middle, then the same command again.
    fake_server.requests = 0
    out = tmp_path / "killed"
    exp = experiment(tmp_path, fake_server.url, out)
    proc = run_cli("run", str(exp), "--no-report", wait=False)
    end = time.time() + 120
    while len(llm_episodes(out)) < 2:
        assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
        assert time.time() < end
        time.sleep(0.02)
    proc.kill()
    proc.wait(10)
    before = fake_server.requests
    assert 2 <= len(llm_episodes(out)) < 6
    proc = run_cli("run", str(exp), "--no-report")
    assert proc.returncode == 0, proc.stderr
    # The killed run's answers came from the cache: at most the one request in flight at the kill is repeated.
    assert n_full <= fake_server.requests <= n_full + 1, (before, fake_server.requests, n_full)
    assert llm_episodes(out) == reference

    # The same experiment from scratch (store removed, cache kept) makes no request at all.
    fake_server.requests = 0
    for f in out.glob("results.sqlite*"):
        f.unlink()
    proc = run_cli("run", str(exp), "--no-report")
    assert proc.returncode == 0, proc.stderr
    assert fake_server.requests == 0
    assert llm_episodes(out) == reference

    # The report reads the LLM rows back from the store (their options re-validate).
    proc = run_cli("report", str(out))
    assert proc.returncode == 0, proc.stderr
    assert "fake-once" in (out / "report.md").read_text()
