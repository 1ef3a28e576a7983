"""Call records: every kind of model call (rank, logprobs, move, message) is stored as it always was.

One scripted OpenAI-compatible server on 127.0.0.1 answers every kind of call
(rankings in Greedy's order, log-probabilities, the reference rule's move,
negotiation messages) and fails or rejects a parameter on demand. Real
episodes against it, live, dry run and failing, give the records that
``res.calls``, the JSONL records file and the store's ``calls`` table hold.
Each is a typed :class:`~goalassign.llm.callrecord.ModelCall`, the episode's
counters are sums over them, and ``golden/call-records.json`` is what the code
wrote for exactly these episodes before the records were typed (the dicts of
commit 78d37a0, captured by ``python tests/test_call_records.py --capture``):
every key and value of every record, the counters, the JSONL lines and the
stored rows must still be the same. Only
what differs between runs is masked: the server's port, latency, the cache key
and fingerprint (they hash the port), and the prompts, as their sha256 (the
prompt texts have their own golden files).
"""

from __future__ import annotations

import hashlib
import json
import re
import sqlite3
import sys
from collections.abc import Iterator
from dataclasses import replace
from http.server import BaseHTTPRequestHandler
from pathlib import Path
from typing import Any

import pytest

from fakeopenai import ScriptedServer, completion, send
from goalassign.execution import EpisodeResult, run_episode
from goalassign.experiment import Store
from goalassign.llm.callrecord import ModelCall
from goalassign.policies.llm import LLMPolicy, LLMRequestError
from goalassign.records import CallRecord
from goalassign.runtime import Runtime
from goalassign.spec import StrategySpec
from goalassign.vocab import CALL_KINDS
from goalassign.world import Scenario, goal_label
from logprob_server import logprob_completion
from oracles import greedy_order, read_table
from storehelp import open_run

GOLDEN = Path(__file__).parent / "golden" / "call-records.json"

_MOVE = re.compile(r"^(up|down|left|right): (?:\((\d+), (\d+)\), )?(free|blocked by [^(]*|off the grid)"
                   r"(?:, (?:(\d+) steps?|(unreachable)))?", re.M)
_WHO = re.compile(r"You are agent (\d+), at \((\d+), (\d+)\), at t=(\d+) on")


def _rule_move(text: str) -> str:
    """The reference rule's move from a move prompt's "Your moves:" lines (nearest legal neighbour)."""
    best: tuple[int, int] | None = None
    move = "stay"
    for order, (name, _r, _c, state, dist, unreachable) in enumerate(_MOVE.findall(text)):
        if state == "free":
            key = (1 << 30 if unreachable else int(dist), order)
            if best is None or key < best:
                best, move = key, name
    return move


class AllKinds(ScriptedServer):
    """Answers ranking, log-probability, move and message calls; ``fail`` makes every request (``"all"``)
    or every move request (``"move"``) a 500,
    ``reject_tiny_temperature`` answers a temperature below 0.01 with OpenAI's 400 once per request."""

    def __init__(self) -> None:
        self.fail: str | None = None
        self.requests = 0
        super().__init__()

    def answer(self, handler: BaseHTTPRequestHandler, body: dict[str, Any], text: str) -> None:
        with self.lock:
            self.requests += 1
        model = body.get("model")
        who = _WHO.search(text)
        if self.fail == "all" or (self.fail == "move" and who is not None):
            send(handler, 500, {"error": {"message": "scripted failure"}})
            return
        temperature = body.get("temperature")
        if model == "min-temp-model" and temperature is not None and 0 < temperature < 0.01:
            send(handler, 400, {"error": {"message": "Invalid 'temperature': expected a value of 0 or at "
                                                  "least 0.01.", "type": "test"}})
            return
        if who is not None:  # a move call: agent 1 walks off the grid at t=0, agent 2 mumbles at t=1
            agent, t = int(who.group(1)), int(who.group(4))
            if (agent, t) == (1, 0):
                answer = '{"move": "down"}'
            elif (agent, t) == (2, 1):
                answer = "I am not sure"
            else:
                answer = json.dumps({"move": _rule_move(text)})
            send(handler, 200, completion(answer, model, 40, 6))
            return
        _, letters, mine, _ = read_table(text)
        order = greedy_order(letters, mine)
        if body.get("logprobs"):
            top = [("The", -0.05)] + [(lab if n % 2 == 0 else " " + lab, -1.0 - n)
                                      for n, lab in enumerate(order[:1])]
            send(handler, 200, logprob_completion(model, top))
            return
        if "Negotiation at t=" in text:
            send(handler, 200, completion(f"I take {order[0] if order else 'nothing'}\n\n  soon", model,
                                       30, 12))
            return
        answer = json.dumps({"reasoning": "nearest first", "explanation": "distance", "ranking": order})
        send(handler, 200, completion(answer, model, 50, 20))


@pytest.fixture(scope="module")
def server() -> Iterator[AllKinds]:
    s = AllKinds()
    yield s
    s.close()


def world() -> Scenario:
    return Scenario.from_cells(5, agents=[[0, 0], [4, 4]], goals=[[2, 1], [3, 3]], obstacles=[[2, 2]],
                               name="kinds")


#: name -> (strategy options, runtime options, what the server fails (AllKinds.fail), run_episode options)
CASES: dict[str, tuple[dict[str, Any], dict[str, Any], str | None, dict[str, Any]]] = {
    "rank": ({"template": "compact", "ranking": "once"}, {"cache": True}, None, {"ranking": "once"}),
    "rank-cached": ({"template": "compact", "ranking": "once"}, {"cache": True}, None, {"ranking": "once"}),
    "rank-adapted": ({"template": "paper", "ranking": "once", "model": "min-temp-model"}, {}, None,
                     {"ranking": "once"}),
    "rank-two-round": ({"template": "compact", "ranking": "once", "protocol": "two-round",
                        "others": "provisional"}, {}, None, {"ranking": "once", "protocol": "two-round"}),
    "rank-every-step": ({"template": "informed", "ranking": "every-step"}, {}, None, {"ranking": "every-step"}),
    "rank-dry": ({"template": "compact", "ranking": "once", "image": True}, {"dry_run": True}, None,
                 {"ranking": "once"}),
    "rank-error": ({"template": "compact", "ranking": "once"}, {}, "all", {"ranking": "once"}),
    "logprobs": ({"template": "compact", "ranking": "once", "ranking_method": "logprobs"}, {"cache": True}, None,
                 {"ranking": "once"}),
    "logprobs-cached": ({"template": "compact", "ranking": "once", "ranking_method": "logprobs"}, {"cache": True},
                        None, {"ranking": "once"}),
    "logprobs-dry": ({"template": "compact", "ranking": "once", "ranking_method": "logprobs"}, {"dry_run": True},
                     None, {"ranking": "once"}),
    "logprobs-error": ({"template": "compact", "ranking": "once", "ranking_method": "logprobs"}, {}, "all",
                       {"ranking": "once"}),
    "move": ({"template": "compact", "ranking": "once", "navigation": "llm"}, {"cache": True}, None,
             {"ranking": "once", "navigation": "llm"}),
    "move-cached": ({"template": "compact", "ranking": "once", "navigation": "llm"}, {"cache": True}, None,
                    {"ranking": "once", "navigation": "llm"}),
    "move-error": ({"template": "compact", "ranking": "once", "navigation": "llm"}, {}, "move",
                   {"ranking": "once", "navigation": "llm"}),
    "move-dry": ({"template": "compact", "ranking": "once", "navigation": "llm"}, {"dry_run": True}, None,
                 {"ranking": "once", "navigation": "llm"}),
    "message": ({"template": "compact", "ranking": "once", "protocol": "negotiate", "rounds": 2}, {"cache": True},
                None, {"ranking": "once", "protocol": "negotiate", "rounds": 2}),
    "message-cached": ({"template": "compact", "ranking": "once", "protocol": "negotiate", "rounds": 2},
                       {"cache": True}, None, {"ranking": "once", "protocol": "negotiate", "rounds": 2}),
    "message-dry": ({"template": "compact", "ranking": "once", "protocol": "negotiate", "rounds": 1},
                    {"dry_run": True}, None, {"ranking": "once", "protocol": "negotiate", "rounds": 1}),
    "message-error": ({"template": "compact", "ranking": "once", "protocol": "negotiate", "rounds": 1}, {}, "all",
                      {"ranking": "once", "protocol": "negotiate", "rounds": 1}),
}


def as_json(call: ModelCall) -> dict[str, Any]:
    """One call record as the plain JSON data it is stored as (checked to be that already)."""
    assert isinstance(call, ModelCall)
    out = call.to_record()
    assert json.loads(json.dumps(out)) == out
    return out


def check_counters(calls: list[ModelCall], stats: dict[str, Any]) -> None:
    """The episode's counters are the sums over its typed records."""
    asked = [c for c in calls if not c.dry_run]
    assert stats["cache_hits"] == sum(c.cache_hit for c in asked)
    assert stats["calls"] == sum(not c.cache_hit for c in asked)
    assert stats["errors"] == sum(c.error is not None for c in asked) == 0
    assert stats["adapted"] == sum(bool(c.adapted) for c in asked)
    for key in ("retries", "prompt_tokens", "completion_tokens"):
        assert stats[key] == sum(getattr(c, key) for c in asked), key
    moves = [c for c in calls if c.kind == "move"]
    assert stats.get("nav_calls", 0) == len(moves)
    assert stats.get("invalid_moves", 0) == sum(not c.legal for c in moves)
    assert stats.get("messages", 0) == sum(c.kind == "message" for c in calls)
    assert {c.kind for c in calls} <= set(CALL_KINDS)


def _mask(value: Any, url: str, key: str | None = None) -> Any:
    """``value`` with what differs between runs masked (see the module docstring)."""
    if key == "messages":
        return "sha256:" + hashlib.sha256(json.dumps(value, sort_keys=True).encode()).hexdigest()
    if key in ("cache_key", "fingerprint") and isinstance(value, str):
        return f"<{key}>"
    if key == "latency_s" and isinstance(value, float) and value > 0:
        return "<latency>"
    if isinstance(value, dict):
        return {k: _mask(v, url, k) for k, v in value.items()}
    if isinstance(value, list):
        return [_mask(v, url) for v in value]
    if isinstance(value, str):
        return value.replace(url, "<url>")
    return value


def run_case(server: AllKinds, tmp: Path, name: str) -> tuple[list[ModelCall], EpisodeResult | None, list[str]]:
    """One case's records (``res.calls``, or the policy's records when the episode failed), its result,
    and the lines of its JSONL records file."""
    opts, rt_opts, fail, ep_opts = CASES[name]
    spec = StrategySpec(policy="llm", base_url=server.url, model=opts.get("model", "scripted"),
                        max_retries=0, concurrency=1, timeout=10.0,
                        **{k: v for k, v in opts.items() if k != "model"})
    records = tmp / "records" / name
    cache = tmp / ("cache-" + name.split("-")[0] + ".sqlite")
    rt = Runtime(cache_path=cache, use_cache=bool(rt_opts.get("cache")), records_dir=records,
                 dry_run=bool(rt_opts.get("dry_run")))
    policy = LLMPolicy(spec, rt, backoff=0.01)
    server.fail = fail
    res: EpisodeResult | None = None
    try:
        res = run_episode(world(), policy, max_steps=12, seed=5, strategy="LLM kinds", **ep_opts)
        calls = list(res.calls)
    except LLMRequestError:
        assert fail, name
        calls = policy.records()
    finally:
        server.fail = None
        policy.close()
    lines = [line for p in sorted(records.glob("*.jsonl")) for line in p.read_text("utf-8").splitlines()]
    return calls, res, lines


def _store_rows(tmp: Path, res: EpisodeResult) -> list[dict[str, Any]]:
    """The ``calls`` rows of ``res`` stored in a fresh results store, their record JSON parsed."""
    sc = world()
    folder = tmp / "store"
    with Store(folder) as store:
        store.register_worlds([(sc.name, sc.to_dict())])
        run = open_run(store, [])  # no strategy registered: the episodes carry their names
        assert store.add_episode(replace(res, trial=0, seed=5), run_id=run)
        store.end_run(run, "finished")
    con = sqlite3.connect(folder / "results.sqlite")
    con.row_factory = sqlite3.Row
    rows = [dict(r) for r in con.execute("SELECT * FROM calls ORDER BY seq")]
    con.close()
    for r in rows:
        r["record"] = json.loads(r["record"])
    return rows


def capture(server: AllKinds, tmp: Path) -> dict[str, Any]:
    """Every case's masked records, counters, JSONL records and (for the first) stored rows."""
    out: dict[str, Any] = {}
    for name in CASES:
        typed, res, lines = run_case(server, tmp, name)
        calls = [as_json(c) for c in typed]
        # The file is the records' JSON with sorted keys, one record a line.
        assert lines == [json.dumps(c, ensure_ascii=False, sort_keys=True) for c in calls], name
        case: dict[str, Any] = {"calls": _mask(calls, server.url)}
        if res is not None:
            check_counters(typed, res.stats)
            case["stats"] = {k: v for k, v in res.stats.items() if k != "llm_seconds"}
            if name in ("rank", "move", "message", "logprobs"):
                case["rows"] = _mask(_store_rows(tmp / name, res), server.url)
        out[name] = case
    return out


def test_every_kind_of_call_is_recorded_and_stored_as_before(server: AllKinds, tmp_path: Path) -> None:
    want = json.loads(GOLDEN.read_text("utf-8"))
    got = capture(server, tmp_path)
    assert sorted(got) == sorted(want)
    for name in want:
        assert got[name] == want[name], name


def test_an_agent_has_one_number_in_every_record(server: AllKinds, tmp_path: Path) -> None:
    """Agents are numbered the same way in every in-memory record: a ranking call's ``ModelCall.agent``,
    its ``CallRecord.agent`` and the ``StepRecord.agents`` entry of the step it ranked for are the same
    0-based agent; the stored forms (the ``calls`` row, the record's JSON) and the prompt give ``agent + 1``."""
    spec = StrategySpec(policy="llm", base_url=server.url, model="scripted", template="compact",
                        ranking="every-step", navigation="llm", max_retries=0, concurrency=1, timeout=10.0)
    policy = LLMPolicy(spec, Runtime(use_cache=False), backoff=0.01)
    try:
        res = run_episode(world(), policy, max_steps=12, seed=5, strategy="LLM kinds", ranking="every-step",
                          navigation="llm", record_steps=True)
    finally:
        policy.close()
    ranks = [c for c in res.calls if c.kind == "rank"]
    steps = {s.t: s for s in res.steps}
    # One ranking call per agent ranked at each step, and nothing else.
    assert sorted((c.step, c.agent) for c in ranks) == sorted((s.t, a) for s in steps.values() for a in s.agents)
    assert len(steps) > 1 and {c.agent for c in ranks} == {0, 1}
    for c in ranks:
        step = steps[c.step]
        j = step.agents.index(c.agent)
        assert tuple(goal_label(g) for g in step.rankings[j]) == c.ranking and step.status[j] == c.status
        r, col = step.positions[j]
        assert f"You are agent {c.agent + 1}, at ({r}, {col})." in c.messages[0]["content"]
        assert step.to_row()["rankings"][str(c.agent + 1)] == list(c.ranking)
    moves = [c for c in res.calls if c.kind == "move"]
    assert moves and all(f"You are agent {c.agent + 1}, at " in c.messages[0]["content"] for c in moves)
    typed = [CallRecord.from_policy(c, world="kinds", strategy="LLM kinds", trial=0, seq=i)
             for i, c in enumerate(res.calls)]
    assert [(c.agent, c.step) for c in typed] == [(c.agent, c.step) for c in res.calls]
    rows = _store_rows(tmp_path, res)
    assert [(r["seq"], r["agent"], r["t"]) for r in rows] == [(i, c.agent + 1, c.step) for i, c in enumerate(res.calls)]
    assert [r["record"]["agent"] for r in rows] == [c.agent + 1 for c in res.calls]


if __name__ == "__main__" and "--capture" in sys.argv:
    import tempfile

    srv = AllKinds()
    try:
        with tempfile.TemporaryDirectory() as d:
            data = capture(srv, Path(d))
    finally:
        srv.close()
    GOLDEN.write_text(json.dumps(data, indent=1, sort_keys=True, ensure_ascii=False) + "\n", "utf-8")
    print(f"wrote {GOLDEN}: {sum(len(c['calls']) for c in data.values())} records")
