"""The openai backend against a scripted HTTP server of our own: faults, retries, records, cache.

The server answers each agent (found by "You are agent N" in the prompt) from
its own script, so results do not depend on the order requests arrive in.
"""

from __future__ import annotations

import json
import re
import time
from collections.abc import Iterator
from http.server import BaseHTTPRequestHandler
from pathlib import Path
from typing import Any

import pytest

from fakeopenai import ScriptedServer, completion, letters_of, send
from goalassign.errors import InputError
from goalassign.execution import run_episode
from goalassign.llm.callrecord import ModelCall
from goalassign.policies.llm import LLMPolicy, LLMRequestError
from goalassign.runtime import Runtime
from goalassign.spec import StrategySpec
from goalassign.world import Scenario

Action = tuple[Any, ...]


class FaultServer(ScriptedServer):
    """OpenAI-compatible /v1/chat/completions with per-agent scripts of actions.

    Actions: ("ok",) a valid ranking in letter order; ("content", text);
    ("status", code, headers); ("hang", seconds); ("garbage",) a non-JSON body;
    ("delay", seconds) then ok; ("length", text) text cut at the token cap. The last action
    of a script repeats.
    """

    def __init__(self) -> None:
        self.scripts: dict[int, list[Action]] = {}
        self.requests: list[dict[str, Any]] = []
        self.in_flight = 0
        self.max_in_flight = 0
        super().__init__()

    def answer(self, handler: BaseHTTPRequestHandler, body: dict[str, Any], text: str) -> None:
        m = re.search(r"You are agent (\d+)", text)
        agent = int(m.group(1)) if m else 0
        with self.lock:
            self.requests.append({"agent": agent, "time": time.monotonic(), "body": body,
                                  "auth": handler.headers.get("Authorization")})
            script = self.scripts.get(agent) or [("ok",)]
            action = script.pop(0) if len(script) > 1 else script[0]
            self.in_flight += 1
            self.max_in_flight = max(self.max_in_flight, self.in_flight)
        try:
            _act(handler, action, body)
        except (BrokenPipeError, ConnectionResetError):
            pass
        finally:
            with self.lock:
                self.in_flight -= 1


def _act(handler: BaseHTTPRequestHandler, action: Action, body: dict[str, Any]) -> None:
    """Carry out one scripted action (see :class:`FaultServer`)."""
    kind = action[0]
    if kind == "hang":
        time.sleep(action[1])
        return
    if kind == "status":
        message = action[3] if len(action) > 3 else f"scripted {action[1]}"
        send(handler, action[1], {"error": {"message": message, "type": "test"}},
             action[2] if len(action) > 2 else None)
        return
    if kind == "garbage":
        send(handler, 200, b"<html>this is not json")
        return
    if kind == "delay":
        time.sleep(action[1])
    if kind in ("content", "length"):
        answer = action[1]
    else:
        letters = letters_of(body, "AB")
        answer = json.dumps({"reasoning": "scripted", "explanation": "letter order", "ranking": letters})
    send(handler, 200, completion(answer, body.get("model"), 100, 10, "length" if kind == "length" else "stop"))


@pytest.fixture()
def server(monkeypatch: pytest.MonkeyPatch) -> Iterator[FaultServer]:
    monkeypatch.setenv("NO_PROXY", "127.0.0.1,localhost")
    monkeypatch.setenv("no_proxy", "127.0.0.1,localhost")
    with FaultServer() as s:
        yield s


def world(k: int = 2) -> Scenario:
    agents = [[0, 0], [4, 4], [0, 4]][:k]
    goals = [[2, 1], [3, 3], [1, 4]][:k]
    return Scenario.from_cells(5, agents=agents, goals=goals, obstacles=[[2, 2]], name=f"faults{k}")


def run(server: FaultServer, tmp: Path, k: int = 2, runtime: Runtime | None = None, **opts: Any):
    spec_opts: dict[str, Any] = {"policy": "llm", "base_url": server.url, "model": "scripted", "ranking": "once",
                                 "template": "compact", "timeout": 5.0, "max_retries": 3, "concurrency": 1}
    spec_opts.update(opts)
    spec = StrategySpec(**spec_opts)
    rt = runtime or Runtime(cache_path=tmp / "cache.sqlite", use_cache=False, records_dir=tmp / "records")
    policy = LLMPolicy(spec, rt, backoff=0.01)
    try:
        return run_episode(world(k), policy, ranking="once", max_steps=30)
    finally:
        policy.close()


def by_agent(res: Any) -> dict[int, ModelCall]:
    """The episode's call records by agent number from 1, as the prompts and the server's scripts number
    them (a record's ``agent`` is 0-based)."""
    return {c.agent + 1: c for c in res.calls}


def test_429_with_retry_after_and_5xx_are_retried(server: FaultServer, tmp_path: Path) -> None:
    server.scripts = {1: [("status", 429, {"Retry-After": "1"}), ("ok",)],
                      2: [("status", 500), ("status", 503), ("ok",)]}
    res = run(server, tmp_path)
    calls = by_agent(res)
    assert calls[1].retries == 1 and calls[1].status == "ok" and calls[1].error is None
    assert calls[2].retries == 2 and calls[2].status == "ok"
    assert res.stats["retries"] == 3 and res.stats["calls"] == 2 and res.stats["status_ok"] == 2
    t1 = [r["time"] for r in server.requests if r["agent"] == 1]
    assert len(t1) == 2 and t1[1] - t1[0] >= 0.9  # Retry-After: 1 honoured
    assert len([r for r in server.requests if r["agent"] == 2]) == 3  # no double retry (SDK retries off)
    assert not res.failed


def _records(tmp: Path) -> dict[int, dict[str, Any]]:
    recs = [json.loads(line) for p in (tmp / "records").glob("*.jsonl") for line in p.read_text().splitlines()]
    return {r["agent"]: r for r in recs}


def test_timeouts_are_retried_then_the_episode_is_an_error(server: FaultServer, tmp_path: Path) -> None:
    """A request that still fails after its retries is never turned into a ranking."""
    server.scripts = {1: [("hang", 1.5), ("ok",)], 2: [("hang", 1.5)]}
    with pytest.raises(LLMRequestError, match=r"1 request\(s\) failed at t=0 \(agent 2.*Timeout"):
        run(server, tmp_path, timeout=0.4, max_retries=1)
    calls = _records(tmp_path)  # both calls are still recorded
    assert calls[1]["retries"] == 1 and calls[1]["status"] == "ok"
    assert calls[2]["retries"] == 1 and "Timeout" in calls[2]["error"] and calls[2]["response"] is None


def test_retries_exhausted_on_500(server: FaultServer, tmp_path: Path) -> None:
    server.scripts = {2: [("status", 500)]}
    with pytest.raises(LLMRequestError, match="500"):
        run(server, tmp_path, max_retries=2)
    assert _records(tmp_path)[2]["retries"] == 2
    assert len([r for r in server.requests if r["agent"] == 2]) == 3


def test_dead_endpoint_stops_at_once_naming_it(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Connection refused at an episode's first call: a one-line error within seconds, no result."""
    import socket
    import subprocess
    import sys

    from goalassign.world import save_scenario

    monkeypatch.setenv("NO_PROXY", "127.0.0.1,localhost")
    with socket.socket() as s:  # a free port that nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    f = save_scenario(world(), tmp_path / "w.yaml")
    t0 = time.monotonic()
    res = subprocess.run([sys.executable, "-c", "from goalassign.cli import main; main()", "simulate", str(f),
                          "--strategy", "llm", "--base-url", f"http://127.0.0.1:{port}/v1", "--model", "local",
                          "--no-cache"], capture_output=True, text=True, timeout=60)
    # No retry loop: retries with backoff would take minutes; 45 s leaves room for a loaded machine's imports.
    assert time.monotonic() - t0 < 45
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and f"127.0.0.1:{port}" in lines[0]
    assert "makespan" not in res.stdout


def test_truncated_answers_are_counted_and_never_cached(server: FaultServer, tmp_path: Path) -> None:
    server.scripts = {1: [("length", '{"reasoning": "I will think about B and then')],
                      2: [("length", '```json\n{"ranking": ["A", "B"], "reasoning": "cut')]}
    rt = Runtime(cache_path=tmp_path / "cache.sqlite", records_dir=tmp_path / "records")
    res = run(server, tmp_path, runtime=rt)
    calls = by_agent(res)
    assert calls[1].status == "truncated" and calls[1].ranking == ("A", "B")  # distance order
    assert calls[2].status == "truncated" and calls[2].ranking == ("A", "B")  # what was readable
    assert res.stats["status_truncated"] == 2 and res.stats["calls"] == 2
    again = run(server, tmp_path, runtime=rt)
    assert again.stats["cache_hits"] == 0 and again.stats["calls"] == 2 and len(server.requests) == 4


def test_random_goal_on_a_bad_answer_is_seeded(server: FaultServer, tmp_path: Path) -> None:
    """on_bad_answer=random: one random unclaimed goal, as the reference code did, but seeded."""
    server.scripts = {1: [("content", "no idea")], 2: [("content", "no idea")]}
    picks = []
    for _ in range(2):
        res = run(server, tmp_path, on_bad_answer="random")
        calls = by_agent(res)
        assert calls[1].status == "fallback" and len(calls[1].ranking) == 1
        picks.append((calls[1].ranking, calls[2].ranking))
    assert picks[0] == picks[1]


def test_paper_template_decodes_as_the_paper(server: FaultServer, tmp_path: Path) -> None:
    """Template 'paper': temperature 1e-7, no response_format, no token cap; JSON from the fenced block."""
    fenced = 'Let me think. {"1": "B"} is not it.\n```json\n{"reasoning": "r", "explanation": "e", "ranking": ["B", "A"]}\n```'
    server.scripts = {1: [("content", fenced)], 2: [("content", fenced)]}
    res = run(server, tmp_path, template="paper")
    body = server.requests[0]["body"]
    assert body["temperature"] == 1e-7 and "response_format" not in body and "max_tokens" not in body
    assert [c.status for c in res.calls] == ["ok", "ok"] and res.calls[0].ranking == ("B", "A")


def test_rejected_tiny_temperature_is_sent_as_zero_and_recorded(server: FaultServer, tmp_path: Path) -> None:
    msg = "Invalid 'temperature': expected a value of 0 or at least 0.01."
    server.scripts = {1: [("status", 400, {}, msg), ("ok",)]}
    res = run(server, tmp_path, template="paper", model="min-temp-model")
    bodies = [r["body"] for r in server.requests]
    assert bodies[0]["temperature"] == 1e-7 and bodies[1]["temperature"] == 0.0
    assert res.calls[0].adapted == {"temperature": 0.0} and res.stats["adapted"] == 2


def test_malformed_answers_never_stop_a_run(server: FaultServer, tmp_path: Path) -> None:
    server.scripts = {1: [("content", "[[[[" * 3000)], 2: [("content", "I would go to B, I think {not json")]}
    res = run(server, tmp_path)
    calls = by_agent(res)
    assert calls[1].status == "fallback" and calls[1].error is None
    assert calls[2].status == "fallback" and calls[2].error is None
    assert str(calls[2].response).startswith("I would go")
    assert not res.failed
    sent = server.requests[0]["body"]["messages"][0]["content"]
    assert isinstance(sent, str)


def test_a_body_that_is_not_a_response_is_a_request_error(server: FaultServer, tmp_path: Path) -> None:
    server.scripts = {1: [("garbage",)]}
    with pytest.raises(LLMRequestError, match="agent 1"):
        run(server, tmp_path, image=True)
    sent = server.requests[0]["body"]["messages"][0]["content"]
    assert sent[1]["type"] == "image_url" and sent[1]["image_url"]["url"].startswith("data:image/png;base64,")


def test_unknown_letters_are_repaired(server: FaultServer, tmp_path: Path) -> None:
    server.scripts = {1: [("content", '{"reasoning": "r", "explanation": "e", "ranking": ["Z", "b", "B"]}')],
                      2: [("content", '```json\n{"ranking": ["goal a", "B)"]}\n```')]}
    res = run(server, tmp_path)
    calls = by_agent(res)
    assert calls[1].status == "repaired" and calls[1].ranking == ("B", "A")
    assert calls[2].status == "ok" and calls[2].ranking == ("A", "B")
    assert res.stats["status_repaired"] == 1 and res.stats["status_ok"] == 1
    assert res.initial_targets == [1, 0]


def test_bad_key_stops_with_a_clear_error(server: FaultServer, tmp_path: Path) -> None:
    server.scripts = {1: [("status", 401)]}
    with pytest.raises(InputError, match="AuthenticationError"):
        run(server, tmp_path)


@pytest.mark.parametrize("cap", [1, 2])
def test_concurrency_caps_requests_in_flight(server: FaultServer, tmp_path: Path, cap: int) -> None:
    server.scripts = {i: [("delay", 0.4)] for i in (1, 2, 3)}
    res = run(server, tmp_path, k=3, concurrency=cap)
    assert server.max_in_flight == cap  # cap 2: two requests were in flight at once (no timing needed)
    assert res.stats["calls"] == 3
    assert [c.agent for c in res.calls] == [0, 1, 2]  # records in agent order


def test_records_cache_and_no_secret(server: FaultServer, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    secret = "sk-test-VERY-SECRET-0123456789"
    monkeypatch.setenv("GA_TEST_KEY", secret)
    rt = Runtime(cache_path=tmp_path / "cache.sqlite", records_dir=tmp_path / "records")
    first = run(server, tmp_path, runtime=rt, api_key_env="GA_TEST_KEY", image=True)
    assert all(r["auth"] == f"Bearer {secret}" for r in server.requests)
    n = len(server.requests)
    assert n == 2 and first.stats["calls"] == 2 and first.stats["cache_hits"] == 0
    second = run(server, tmp_path, runtime=rt, api_key_env="GA_TEST_KEY", image=True)
    assert len(server.requests) == n  # zero model calls the second time
    assert second.stats["calls"] == 0 and second.stats["cache_hits"] == 2
    assert second.initial_targets == first.initial_targets
    assert second.stats["prompt_tokens"] == first.stats["prompt_tokens"] == 200
    third = run(server, tmp_path, runtime=Runtime(cache_path=rt.cache_path, use_cache=False,
                                                  records_dir=rt.records_dir), api_key_env="GA_TEST_KEY", image=True)
    assert third.stats["calls"] == 2 and len(server.requests) == n + 2

    files = [p for p in tmp_path.rglob("*") if p.is_file()]
    assert any(p.suffix == ".jsonl" for p in files) and any(p.suffix == ".png" for p in files)
    for p in files:
        assert secret.encode() not in p.read_bytes(), p
    jsonl = next(p for p in files if p.suffix == ".jsonl")
    recs = [json.loads(line) for line in jsonl.read_text().splitlines()]
    assert len(recs) == 2
    rec = recs[0]
    for key in ("world", "agent", "step", "round", "template", "template_sha", "messages", "response", "ranking",
                "status", "model", "parameters", "prompt_tokens", "completion_tokens", "latency_s", "retries",
                "cache_hit"):
        assert key in rec, key
    image_part = rec["messages"][0]["content"][1]
    assert image_part["type"] == "image" and (tmp_path / "records" / image_part["path"]).is_file()
    assert len(list((tmp_path / "records" / "images").iterdir())) == 1  # saved once
    # The request itself carried the image as a data URL content part.
    sent = server.requests[0]["body"]["messages"][0]["content"]
    assert sent[1]["type"] == "image_url" and sent[1]["image_url"]["url"].startswith("data:image/png;base64,")


def test_request_shapes(server: FaultServer, tmp_path: Path) -> None:
    run(server, tmp_path, temperature=0.3, llm_seed=42, max_tokens=77)  # template compact
    body = server.requests[0]["body"]
    assert isinstance(body["messages"][0]["content"], str)  # plain string without an image
    assert body["temperature"] == 0.3 and body["seed"] == 42 and body["max_tokens"] == 77
    assert body["response_format"]["type"] == "json_object"  # default for a non-OpenAI endpoint
    assert body["response_format"]["schema"]["properties"]["ranking"]["items"]["enum"] == ["A", "B"]
    server.requests.clear()
    run(server, tmp_path, structured="json_schema")
    fmt = server.requests[0]["body"]["response_format"]
    assert fmt["type"] == "json_schema" and fmt["json_schema"]["strict"] is True
    server.requests.clear()
    run(server, tmp_path, structured="none")
    assert "response_format" not in server.requests[0]["body"]


def test_default_structured_mode() -> None:
    from goalassign.llm.backends import default_structured

    assert default_structured("https://api.openai.com/v1") == "json_schema"
    assert default_structured("http://127.0.0.1:8080/v1") == "json_object"


def test_dry_run_prints_prompts_and_calls_nothing(tmp_path: Path) -> None:
    from click.testing import CliRunner

    from goalassign.cli import cli
    from goalassign.world import save_scenario

    f = save_scenario(world(), tmp_path / "tiny.yaml")
    res = CliRunner().invoke(cli, ["simulate", str(f), "--strategy", "llm", "--image", "--dry-run",
                                   "--records", str(tmp_path / "rec")])
    assert res.exit_code == 0, res.output
    assert res.output.count("===== ") == 2 and "You are agent 2" in res.output
    assert len(list((tmp_path / "rec" / "images").glob("*.png"))) >= 1
    recs = [json.loads(line) for p in (tmp_path / "rec").glob("*.jsonl") for line in p.read_text().splitlines()]
    assert recs and all(r["dry_run"] and r["response"] is None for r in recs)


def test_every_step_prompts_carry_memory_and_previous_targets(server: FaultServer, tmp_path: Path) -> None:
    spec = StrategySpec(policy="llm", base_url=server.url, model="scripted", ranking="every-step",
                        template="paper", concurrency=2)
    policy = LLMPolicy(spec, Runtime(use_cache=False), backoff=0.01)
    try:
        res = run_episode(world(2), policy, ranking="every-step", max_steps=30, record_steps=True)
    finally:
        policy.close()
    assert not res.failed and res.stats["calls"] == len(res.calls) > 2
    later = [c for c in res.calls if c.step == 1 and c.agent == 0][0]  # agent 1
    text = later.messages[0]["content"]
    assert "Goals the other agents have committed to: agent 2 -> " in text
    assert "Your last moves (up to five): " in text and " from (0, 0) to " in text  # direction, from, to
    assert "Your earlier goal choices: step 0: goal " in text and "(letter order)" in text
    assert res.steps[0].to_row()["reasoning"] == {"1": "scripted", "2": "scripted"}  # reasoning reaches the steps


def test_two_round_protocol_shows_provisional_choices(server: FaultServer, tmp_path: Path) -> None:
    spec = StrategySpec(policy="llm", base_url=server.url, model="scripted", ranking="once", template="compact",
                        protocol="two-round", others="provisional")
    policy = LLMPolicy(spec, Runtime(use_cache=False), backoff=0.01)
    try:
        res = run_episode(world(2), policy, ranking="once", protocol="two-round", max_steps=30)
    finally:
        policy.close()
    assert [(c.agent, c.round) for c in res.calls] == [(0, 1), (1, 1), (0, 2), (1, 2)]
    r2 = res.calls[2].messages[0]["content"]
    assert "(round 2)" in r2 and "provisional first-round choices: agent 2 -> B" in r2
    assert "provisional" not in res.calls[0].messages[0]["content"]


def test_cli_runtime_options(server: FaultServer, tmp_path: Path) -> None:
    from click.testing import CliRunner

    from goalassign.cli import cli
    from goalassign.world import save_scenario

    f = save_scenario(world(), tmp_path / "w.yaml")
    base = ["simulate", str(f), "--strategy", "llm", "--base-url", server.url, "--model", "scripted",
            "--ranking", "once", "--template", "compact", "--cache", str(tmp_path / "c.sqlite"), "--json"]

    def once(*extra: str) -> dict[str, Any]:
        res = CliRunner().invoke(cli, [*base, *extra])
        assert res.exit_code == 0, res.output
        return dict(json.loads(res.output.strip().splitlines()[-1]))

    first = once("--records", str(tmp_path / "rec"))
    assert first["calls"] == 2 and first["cache_hits"] == 0 and first["status_ok"] == 2
    assert first["prompt_tokens"] == 200 and first["completion_tokens"] == 20 and first["cost_usd"] == 0.0
    assert len(list((tmp_path / "rec").glob("*.jsonl"))) == 1
    second = once()
    assert second["calls"] == 0 and second["cache_hits"] == 2 and len(server.requests) == 2
    third = once("--no-cache")
    assert third["calls"] == 2 and len(server.requests) == 4
    assert first["assignment"] == second["assignment"] == third["assignment"]


def test_unsupported_parameters_are_adapted(server: FaultServer, tmp_path: Path) -> None:
    """Newer OpenAI models reject max_tokens (use max_completion_tokens) and a non-default temperature."""
    rename = "Unsupported parameter: 'max_tokens' is not supported with this model. Use 'max_completion_tokens' instead."
    drop = "Unsupported value: 'temperature' does not support 0.0 with this model."
    server.scripts = {1: [("status", 400, {}, rename), ("status", 400, {}, drop), ("ok",)]}
    res = run(server, tmp_path, model="adapt-test-model")
    assert res.stats["status_ok"] == 2 and res.stats["errors"] == 0
    bodies = [r["body"] for r in server.requests]
    assert "max_tokens" in bodies[0] and "max_completion_tokens" in bodies[1] and "temperature" in bodies[1]
    assert "temperature" not in bodies[2]
    assert all("max_tokens" not in b and "temperature" not in b for b in bodies[3:])  # remembered


def test_simulate_with_a_failing_endpoint_prints_one_line(server: FaultServer, tmp_path: Path) -> None:
    import subprocess
    import sys

    from goalassign.world import save_scenario

    server.scripts = {1: [("status", 500)], 2: [("status", 500)]}
    f = save_scenario(world(), tmp_path / "w.yaml")
    res = subprocess.run([sys.executable, "-c", "from goalassign.cli import main; main()", "simulate", str(f),
                          "--strategy", "llm", "--base-url", server.url, "--model", "m", "--max-retries", "0",
                          "--no-cache", "--json"], capture_output=True, text=True, timeout=60,
                         env={**__import__("os").environ, "NO_PROXY": "127.0.0.1"})
    assert res.returncode == 1 and res.stdout == ""
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "500" in lines[0]
