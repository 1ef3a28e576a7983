"""LLM rows through `goalassign run`: honest names for stand-in rows, and no result from a failed request.

Real subprocesses of the CLI, real SQLite stores, and oracle / scripted servers on
127.0.0.1 (tests/oracles.py): what a user sees on stdout, stderr and in the files.
"""

from __future__ import annotations

import csv
import json
import socket
import sqlite3
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import yaml

from oracles import OracleServer

pytestmark = pytest.mark.slow

LLM_ROW = {"name": "GPT-4.1 every step, distances", "policy": "llm", "backend": "openai", "model": "gpt-4.1",
           "ranking": "every-step", "image": True}


@pytest.fixture()
def oracle() -> Iterator[OracleServer]:
    s = OracleServer("greedy")
    yield s
    s.close()


def cli(*args: str, env: dict[str, str] | None = None, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    import os

    e = {k: v for k, v in os.environ.items() if k not in ("OPENAI_API_KEY", "OPENAI_BASE_URL")}
    e.update(NO_PROXY="127.0.0.1,localhost", **(env or {}))
    return subprocess.run([sys.executable, "-c", "from goalassign.cli import main; main()", *args],
                          capture_output=True, text=True, timeout=timeout, env=e)


def experiment(tmp: Path, strategies: list[dict[str, Any]], **extra: Any) -> Path:
    data = {"title": "t", "worlds": {"preset": "paper", "count": 6, "seed": 0}, "out": str(tmp / "out"),
            "strategies": strategies, **extra}
    path = tmp / "exp.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def test_a_stand_in_row_says_so_everywhere(oracle: OracleServer, tmp_path: Path) -> None:
    """No API key: the GPT-4.1 row runs another model on 2 worlds, and its name and cells say both."""
    exp = experiment(tmp_path, [
        {"name": "Optimal", "policy": "optimal"},
        {"name": "Greedy", "policy": "greedy", "ranking": "every-step"},
        LLM_ROW,
    ], fallback={"action": "swap", "subset": ["w00000", "w00001"],
                 "set": {"base_url": oracle.url, "model": "oracle-greedy", "image": False}})
    res = cli("run", str(exp), "--workers", "1")
    assert res.returncode == 0, res.stderr
    label = "oracle-greedy, stand-in for GPT-4.1 every step, distances (2 worlds)"
    # the run ends by printing the table, and prints progress lines when stderr is not a terminal
    assert label in res.stdout and res.stdout.splitlines()[0].startswith("Strategy")
    assert "progress: 14/14 episodes" in res.stderr
    out = tmp_path / "out"
    with (out / "table.csv").open() as fh:
        table = {r["strategy"]: r for r in csv.DictReader(fh)}
    assert set(table) == {"Optimal", "Greedy", label}
    assert table[label]["name"] == "GPT-4.1 every step, distances" and table[label]["worlds"] == "2"
    page = (out / "report.html").read_text()
    assert label in page and "(n=2)" in page  # the mean cell of a partial row says how many worlds
    md = (out / "report.md").read_text()
    row = next(line for line in md.splitlines() if line.startswith(f"| {label} (pipeline check) |"))
    assert "(n=2)" in row.split("|")[2]
    # the oracle answers as Greedy would: equal means on the same worlds
    con = sqlite3.connect(out / "results.sqlite")
    got = dict(con.execute("SELECT world, makespan FROM episodes WHERE strategy=?", (LLM_ROW["name"],)).fetchall())
    want = dict(con.execute("SELECT world, makespan FROM episodes WHERE strategy='Greedy' AND world IN "
                            "('w00000', 'w00001')").fetchall())
    assert got == want and len(got) == 2
    rep = cli("replay", str(out), "--world", "w00000", "--strategy", LLM_ROW["name"], "--out",
              str(tmp_path / "r.html"))
    assert rep.returncode == 0, rep.stderr
    assert "stand-in for GPT-4.1" in (tmp_path / "r.html").read_text()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_a_dead_endpoint_stops_the_run_before_any_episode(tmp_path: Path) -> None:
    port = _free_port()
    row = {**LLM_ROW, "base_url": f"http://127.0.0.1:{port}/v1", "model": "local", "image": False}
    exp = experiment(tmp_path, [{"name": "Greedy", "policy": "greedy", "ranking": "every-step"}, row])
    res = cli("run", str(exp), "--workers", "1", "--no-report", timeout=60)
    assert res.returncode == 2, res.stderr
    last = res.stderr.strip().splitlines()[-1]
    assert last.startswith("error: ") and f"127.0.0.1:{port}" in last
    # decided before work (issue 21, item 6): no plan printed, no store, no classical episode either
    assert "episodes planned" not in res.stderr and not (tmp_path / "out" / "results.sqlite").exists()


def test_a_request_that_keeps_failing_is_an_error_and_a_rerun_retries_it(tmp_path: Path) -> None:

    from fakeopenai import Loopback, QuietHandler, completion, send
    from oracles import oracle_ranking

    state = {"fail": True}

    class Flaky(QuietHandler):
        """HTTP 503 while state['fail'], then the greedy oracle's answers."""

        def do_POST(self) -> None:
            body = json.loads(self.rfile.read(int(self.headers.get("Content-Length", 0))))
            if state["fail"]:
                send(self, 503, {"error": {"message": "overloaded", "type": "test"}})
                return
            ranking = oracle_ranking("greedy", body["messages"][0]["content"])
            answer = "```json\n" + json.dumps({"reasoning": "r", "explanation": "e", "ranking": ranking}) + "\n```"
            send(self, 200, completion(answer, body.get("model"), 10, 10))

    flaky = Loopback(Flaky)
    try:
        row = {**LLM_ROW, "base_url": flaky.url, "model": "local", "image": False, "max_retries": 1}
        exp = experiment(tmp_path, [row], worlds={"preset": "paper", "count": 2, "seed": 0})
        res = cli("run", str(exp), "--workers", "1", "--no-report")
        assert res.returncode == 1 and "503" in res.stderr
        con = sqlite3.connect(tmp_path / "out" / "results.sqlite")
        assert con.execute("SELECT COUNT(*) FROM episodes").fetchone()[0] == 0  # an error, not a result
        errors = con.execute("SELECT world, strategy, error FROM errors ORDER BY world").fetchall()
        con.close()
        assert [e[:2] for e in errors] == [("w00000", LLM_ROW["name"]), ("w00001", LLM_ROW["name"])]
        assert all("503" in e[2] for e in errors)
        rep = cli("report", str(tmp_path / "out"))
        assert rep.returncode == 0 and "2 episode(s) ended in an error and have no result" in (
            tmp_path / "out" / "report.md").read_text()
        state["fail"] = False  # the endpoint recovers: the same command retries both episodes
        res = cli("run", str(exp), "--workers", "1", "--no-report")
        assert res.returncode == 0, res.stderr
        stats = [json.loads(s) for (s,) in sqlite3.connect(tmp_path / "out" / "results.sqlite")
                 .execute("SELECT stats FROM episodes")]
        assert len(stats) == 2 and all(s["errors"] == 0 and s["status_ok"] == s["calls"] > 0 for s in stats)
        cli("report", str(tmp_path / "out"))
        assert "ended in an error" not in (tmp_path / "out" / "report.md").read_text()  # retried: none pending
    finally:
        flaky.close()
