"""One model-call path (goalassign.llm.session): every kind of call through ModelSession.ask, backends
known by their capabilities, and the classical declaration asked without advancing a policy's state.

The session is driven against a real OpenAI-compatible server on 127.0.0.1 (the openai SDK, real HTTP)
and a real SQLite answer cache; the policies are the library's own.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from http.server import BaseHTTPRequestHandler
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from fakeopenai import ScriptedServer, completion, send
from goalassign.distance import Distances
from goalassign.errors import InputError
from goalassign.llm.backends import (
    LlamaCppBackend,
    OpenAIBackend,
    Request,
    capabilities,
    make_backend,
)
from goalassign.llm.cache import cache_key
from goalassign.llm.pricing import price_of
from goalassign.llm.session import LLMRequestError, ModelSession, key_parameters
from goalassign.policies import make_policy
from goalassign.runtime import Runtime
from goalassign.spec import StrategySpec
from goalassign.state import AgentView, EpisodeContext, EpisodeState, Message
from goalassign.world import Scenario


class CountingServer(ScriptedServer):
    """Answers every chat request with ``"hello"`` (or HTTP 400 when ``fail``), counting the requests."""

    def __init__(self) -> None:
        self.count = 0
        self.fail = False
        self.bodies: list[dict[str, Any]] = []
        super().__init__()

    def answer(self, handler: BaseHTTPRequestHandler, body: dict[str, Any], text: str) -> None:
        with self.lock:
            self.count += 1
            self.bodies.append(body)
        if self.fail:
            send(handler, 400, {"error": {"message": "bad request", "type": "invalid_request_error"}})
            return
        send(handler, 200, completion("hello", body.get("model"), 12, 3))


@pytest.fixture
def server() -> Iterator[CountingServer]:
    with CountingServer() as srv:
        yield srv


def scenario() -> Scenario:
    return Scenario.from_cells(4, [[0, 0], [3, 3]], [[0, 3], [3, 0]])


def session(server: CountingServer, tmp: Path, *, scope: str | None = None, dry_run: bool = False) -> ModelSession:
    rt = Runtime(cache_path=tmp / "cache.sqlite", dry_run=dry_run)
    s = ModelSession(backend_name="openai", make_backend=lambda: make_backend("openai", base_url=server.url,
                                                                              model="m", max_retries=0),
                     runtime=rt, strategy="LLM", fingerprint="f" * 16, concurrency=1, llm_seed=5, scope=scope)
    sc = scenario()
    s.start(EpisodeContext(sc, Distances(sc), seed=1, world_id="w"), "LLM-f")
    return s


def ask(s: ModelSession, text: str = "say hello") -> tuple[Any, Any]:
    messages = [{"role": "user", "content": text}]
    return s.ask("message", messages, Request(messages, 0.0, s.seed, 8, None, "none"), agent=1, step=2, round=1)


def test_backends_are_known_by_their_capabilities_not_their_names() -> None:
    assert capabilities("llama-cpp") is LlamaCppBackend.capabilities and capabilities("llama-cpp").local
    assert capabilities(None, "http://127.0.0.1:1/v1") is OpenAIBackend.capabilities
    assert capabilities(None, None).local  # no base_url: the embedded model
    assert OpenAIBackend.capabilities.top_logprobs == 20 and LlamaCppBackend.capabilities.top_logprobs is None
    assert LlamaCppBackend.capabilities.grammar and not OpenAIBackend.capabilities.grammar
    with pytest.raises(InputError, match="unknown backend 'vllm'"):
        capabilities("vllm")
    assert price_of("gpt-4.1", "llama-cpp") == (0.0, 0.0)  # a local backend is free whatever the model
    assert price_of("gpt-4.1", "someone-else", None, {"gpt-4.1": (2.0, 8.0)}) == (2.0, 8.0)


def test_key_parameters_keep_each_kind_of_call_in_its_own_order() -> None:
    req = Request([], 0.5, 7, 32, {"type": "object"}, "json_object")
    assert list(key_parameters("rank", req)) == ["temperature", "seed", "max_tokens", "structured", "schema"]
    assert list(key_parameters("move", req)) == ["kind", "temperature", "seed", "max_tokens", "structured", "schema"]
    assert key_parameters("message", req) == {"kind": "message", "temperature": 0.5, "seed": 7, "max_tokens": 32}
    lp = Request([], 0.0, 7, 1, logprobs_of=("A",), top_logprobs=20)
    assert key_parameters("logprobs", lp) == {"method": "logprobs", "temperature": 0.0, "seed": 7, "max_tokens": 1,
                                              "top_logprobs": 20}


def test_one_call_is_asked_once_then_answered_by_the_cache(server: CountingServer, tmp_path: Path) -> None:
    s = session(server, tmp_path)
    try:
        reply, call = ask(s)
        assert reply is not None and reply.text == "hello" and server.count == 1
        assert server.bodies[0]["seed"] == 5 and server.bodies[0]["max_tokens"] == 8
        ident = s.backend.identity()
        messages = [{"role": "user", "content": "say hello"}]
        params = {"kind": "message", "temperature": 0.0, "seed": 5, "max_tokens": 8}
        assert call.cache_key == cache_key(ident, params, messages)  # no scope: the strategy's own key
        assert (call.kind, call.agent, call.step, call.response, call.cache_hit) == ("message", 1, 2, "hello", False)
        assert call.to_record()["agent"] == 2 and dict(call.parameters) == params  # stored: the number from 1
        again, hit = ask(s)
        assert again is not None and again.text == "hello" and hit.cache_hit and hit.latency_s == 0.0
        assert server.count == 1  # the cache answered
        s.settle([call, hit])
        assert s.counters["calls"] == 1 and s.counters["cache_hits"] == 1 and s.counters["completion_tokens"] == 6
        assert [c.to_record() for c in s.records] == [call.to_record(), hit.to_record()]
    finally:
        s.close()


def test_a_scope_is_mixed_into_every_cache_key(server: CountingServer, tmp_path: Path) -> None:
    plain = session(server, tmp_path)
    scoped = session(server, tmp_path, scope="fingerprint-t0")
    try:
        _, a = ask(plain)
        _, b = ask(scoped)
        assert a.cache_key != b.cache_key and not b.cache_hit and server.count == 2
        _, c = ask(scoped)
        assert c.cache_hit and c.cache_key == b.cache_key
    finally:
        plain.close()
        scoped.close()


def test_a_dry_run_asks_nothing(server: CountingServer, tmp_path: Path) -> None:
    s = session(server, tmp_path, dry_run=True)
    messages = [{"role": "user", "content": "x"}]
    reply, call = s.ask("move", messages, Request(messages, 0.0, s.seed, 32, None, "none"), agent=0, step=0,
                        dry='{"move": "up"}', dry_notes=("dry run",))
    assert reply is None and call.dry_run and call.response == '{"move": "up"}' and call.notes == ("dry run",)
    assert server.count == 0 and s.cache is None
    s.settle([call])
    assert s.counters["calls"] == 0 and len(s.records) == 1
    s.close()


def test_a_failed_request_is_noted_then_raised(server: CountingServer, tmp_path: Path) -> None:
    server.fail = True
    s = session(server, tmp_path)
    try:
        reply, call = ask(s)
        assert reply is None and call.error is not None and call.response is None
        with pytest.raises(LLMRequestError, match=r"1 message request\(s\) failed at t=2 \(agent 2, openai\)"):
            s.settle([call], what="message request")
        assert s.counters["errors"] == 1 and s.records == [call]
    finally:
        s.close()


def test_the_records_file_holds_every_noted_call(server: CountingServer, tmp_path: Path) -> None:
    rt = Runtime(cache_path=tmp_path / "cache.sqlite", records_dir=tmp_path / "records")
    s = ModelSession(backend_name="openai", make_backend=lambda: make_backend("openai", base_url=server.url, model="m"),
                     runtime=rt, strategy="LLM", fingerprint="f", concurrency=2)
    sc = scenario()
    s.start(EpisodeContext(sc, Distances(sc), seed=3, world_id="w 1", trial=2), "LLM-f")
    try:
        results = s.map(lambda text: ask(s, text), ["one", "two"])
        s.settle([call for _, call in results])
    finally:
        s.close()
    lines = (tmp_path / "records" / "w_1-LLM-f-t2.jsonl").read_text().splitlines()
    assert [json.loads(x)["messages"][0]["content"] for x in lines] == ["one", "two"]  # agent order
    assert len({json.loads(x)["parameters"]["seed"] for x in lines}) == 1  # one seed for the episode


def views(sc: Scenario, t: int = 0) -> list[AgentView]:
    st = EpisodeState(sc, Distances(sc), t, np.array(sc.agents, dtype=np.int64), np.ones(sc.k, dtype=bool),
                      list(range(len(sc.goals))), np.full(sc.k, -1))
    return [AgentView(i, st) for i in range(sc.k)]


@pytest.mark.parametrize("name", ["random", "auction", "greedy", "optimal"])
def test_a_classical_declaration_leaves_the_policy_as_it_was(name: str) -> None:
    sc = Scenario.from_cells(5, [[0, 0], [4, 4], [2, 2]], [[0, 4], [4, 0], [2, 3]])
    plain, declaring = (make_policy(StrategySpec(policy=name)) for _ in range(2))
    for p in (plain, declaring):
        p.start(EpisodeContext(sc, Distances(sc), seed=9))
    said = declaring.declare(views(sc), 1, 1, 64)
    assert all(isinstance(m, Message) and m.tokens == 1 and m.round == 1 for m in said)
    assert [m.agent for m in said] == [0, 1, 2]
    first = [r.goals for r in plain.rank_many(views(sc))]
    assert [m.text for m in said] == [f"goal {'ABC'[g[0]]}" for g in first]  # the current first choice
    assert [r.goals for r in declaring.rank_many(views(sc))] == first  # the stream was not advanced
    assert declaring.stats() == plain.stats()  # nor the counters (the auction's messages)


def test_only_a_model_policy_chooses_moves() -> None:
    with pytest.raises(TypeError, match="navigation 'llm' needs an LLM policy, not 'greedy'"):
        make_policy(StrategySpec(policy="greedy")).choose_moves([])
