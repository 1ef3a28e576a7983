"""Records: 0-based steps labelled only for display, one to_row per record, typed worker outcomes."""

from __future__ import annotations

import csv
import json
import pickle
import sqlite3
from dataclasses import replace
from pathlib import Path

import numpy as np

from goalassign import StrategySpec, generate, run_strategy
from goalassign.bench import run_bench, write_outputs
from goalassign.experiment import Store
from goalassign.experiment.runner import run_cpu_task
from goalassign.llm.backends import Reply
from goalassign.llm.callrecord import ModelCall
from goalassign.llm.calls import Completion
from goalassign.records import (
    CallRecord,
    EpisodeDone,
    EpisodeFailed,
    EpisodeRecord,
    StepRecord,
    plain,
)
from goalassign.state import Ranking
from goalassign.world import Scenario
from storehelp import open_run


def _two_round() -> Scenario:
    return Scenario.from_cells(5, [[0, 0], [0, 4]], [[0, 2], [4, 4]])


def test_step_records_are_zero_based_and_labelled_only_by_to_row() -> None:
    res = run_strategy(_two_round(), StrategySpec(policy="greedy", protocol="two-round"), record_steps=True)
    first = res.steps[0]
    assert first.t == 0 and first.agents == (0, 1)
    assert first.positions == ((0, 0), (0, 4))
    assert first.targets == (0, 1) and first.provisional == (0, 1)
    assert all(set(r) == {0, 1} for r in first.rankings)
    row = first.to_row()
    assert row["positions"] == {"1": [0, 0], "2": [0, 4]}
    assert row["targets"] == {"1": "A", "2": "B"} and row["provisional"] == {"1": "A", "2": "B"}
    assert list(row) == ["t", "positions", "rankings", "targets", "status", "provisional", "round1"]
    # The labelled form reads back to the same record, every step.
    assert [StepRecord.from_row(s.to_row()) for s in res.steps] == res.steps


def test_step_row_with_reasoning_and_no_target() -> None:
    step = StepRecord(t=3, agents=(2, 0), positions=((1, 1), (0, 0)), rankings=((27,), ()),
                      targets=(27, -1), status=("repaired", "fallback"), reasoning=("near", None))
    row = step.to_row()
    assert row == {"t": 3, "positions": {"3": [1, 1], "1": [0, 0]}, "rankings": {"3": ["AB"], "1": []},
                   "targets": {"3": "AB", "1": None}, "status": {"3": "repaired", "1": "fallback"},
                   "reasoning": {"3": "near"}}
    assert StepRecord.from_row(row) == step
    assert json.loads(json.dumps(row)) == row


def test_episode_record_is_plain_and_matches_every_output(tmp_path: Path) -> None:
    sc = generate("paper", 1, seed=2).scenarios[0]
    spec = StrategySpec(policy="greedy")
    res = run_strategy(sc, spec, record_steps=True)
    rec = replace(res, trial=1, seed=7, wall_s=0.5)
    assert pickle.loads(pickle.dumps(rec)) == rec  # crosses process and Ray boundaries as is
    assert not any(isinstance(v, np.generic) for v in rec.to_row().values())
    assert rec.to_json(paths=True, steps=True) == res.to_json(paths=True, steps=True)
    assert rec.to_row()["status_ok"] == res.stats["status_ok"] and rec.to_row()["trial"] == 1
    # bench's episodes.csv is exactly the records' rows
    rows = run_bench([spec], scenarios=[sc], workers=1)
    assert rows == [run_strategy(sc, spec).to_row()]  # greedy: no seed used
    write_outputs(tmp_path / "b", rows, [])
    with (tmp_path / "b" / "episodes.csv").open() as fh:
        header = next(csv.reader(fh))
    assert header[:12] == ["world", "strategy", "trial", "agents", "execution", "ranking", "makespan",
                           "static_makespan", "optimal_makespan", "failed", "collisions", "sum_of_costs"]
    # The store gives back the record it was given (plus when and by which run it was written).
    with Store(tmp_path / "s") as store:
        store.register_worlds([(sc.name, sc.to_dict())])
        run = open_run(store, [])  # no strategy registered: the episodes carry their names
        assert store.add_episode(rec, run_id=run)
        assert not store.add_episode(rec, run_id=run)  # already there
        store.end_run(run, "finished")
        (ep,) = store.episodes(heavy=True)
        (light,) = store.episodes()
    assert isinstance(ep, EpisodeRecord) and ep.run_id == run and ep.finished_at is not None
    assert replace(ep, run_id=None, finished_at=None) == rec
    assert (ep.trial, ep.seed, ep.wall_s, ep.makespan) == (1, 7, 0.5, res.makespan)
    assert ep.stats.statuses == rec.stats.statuses and ep.stats.policy == rec.stats.policy
    assert ep.to_json(paths=True, steps=True) == rec.to_json(paths=True, steps=True)
    assert light.paths == [] and light.steps == [] and light.to_row() == rec.to_row()


def test_call_records_read_the_typed_record_and_store_agent_numbers_from_one(tmp_path: Path) -> None:
    head = ModelCall(kind="rank", world="w1", trial=0, strategy="LLM", fingerprint="f", agent=1, step=4, round=1,
                     backend="openai", parameters={"temperature": 0.0}, messages=({"role": "user", "content": "rank"},),
                     template="compact", template_sha="abc")
    reply = Reply(text='{"ranking": ["B", "A"]}', prompt_tokens=100, completion_tokens=20, model="gpt-4.1-2025",
                  finish_reason="stop")
    typed = head.answered(Completion(reply, None, 0, 0.0, True), identity={"backend": "openai", "model": "gpt-4.1"},
                          cache_key="k").ranked(Ranking([1, 0], "ok"))
    call = CallRecord.from_policy(typed, world="w1", strategy="LLM", trial=0, seq=3)
    assert (call.agent, call.step, call.cached, call.completion_tokens, call.model) == (1, 4, True, 20, "gpt-4.1")
    assert (call.status, call.latency_s, call.cost_usd) == ("ok", 0.0, None)
    row = call.to_row()
    assert (row["agent"], row["t"], row["cached"], row["seq"]) == (2, 4, 1, 3)
    assert json.loads(row["record"]) == typed.to_record() == call.record
    assert call.record["ranking"] == ["B", "A"] and call.record["response_model"] == "gpt-4.1-2025"
    # A record as plain JSON data (a stored call record, or a JSONL records file's line) reads by key, as before.
    plain = {"agent": 2, "step": 4, "model": "gpt-4.1", "status": "ok", "cache_hit": True, "prompt_tokens": 100,
             "completion_tokens": np.int64(20), "latency_s": 0.25, "backend": "openai",
             "messages": [{"role": "user", "content": "rank"}]}
    old = CallRecord.from_json(plain, world="w1", strategy="LLM", trial=0, seq=3)
    assert (old.agent, old.step, old.cached, old.completion_tokens, old.latency_s) == (1, 4, True, 20, 0.25)
    assert json.loads(old.to_row()["record"])["completion_tokens"] == 20
    # Through the store: the calls row, and its cost from the price table (no cost_usd in the record).
    sc = Scenario.from_cells(4, [[0, 0]], [[3, 3]])
    ep = replace(run_strategy(sc, "greedy"), calls=[typed])
    with Store(tmp_path / "s") as store:
        store.register_worlds([(sc.name, sc.to_dict())])
        run = open_run(store, [])  # no strategy registered: the episodes carry their names
        assert store.add_episode(ep, run_id=run)
        store.end_run(run, "finished")
    con = sqlite3.connect(tmp_path / "s" / "results.sqlite")
    t, agent, cached, cost = con.execute("SELECT t, agent, cached, cost_usd FROM calls").fetchone()
    con.close()
    assert (t, agent, cached) == (4, 2, 1) and cost is not None and cost > 0


def test_workers_return_typed_outcomes() -> None:
    sc = generate("paper", 1, seed=5).scenarios[0]
    specs = [StrategySpec(name="G", policy="greedy").model_dump_json()]
    data = dict(sc.to_dict(), name="w0")
    outcomes = run_cpu_task((data, 0, [("G", 0, 11), ("missing", 0, 12)], specs, False))
    done, failed = outcomes
    assert isinstance(done, EpisodeDone) and done.record.seed == 11 and done.record.world == "w0"
    assert done.record.wall_s is not None and done.record.makespan == run_strategy(sc, "greedy").makespan
    assert isinstance(failed, EpisodeFailed) and not failed.fatal
    assert (failed.name, failed.seed, failed.world) == ("missing", 12, "w0") and "KeyError" in failed.error
    assert pickle.loads(pickle.dumps(outcomes)) == outcomes


def test_replay_reads_the_stored_steps(tmp_path: Path) -> None:
    from goalassign.replay import frames

    sc = Scenario.from_cells(3, [[0, 0], [0, 1]], [[0, 2], [2, 1]])
    res = run_strategy(sc, StrategySpec(policy="greedy"), record_steps=True)
    with Store(tmp_path / "s") as store:
        store.register_worlds([(sc.name, sc.to_dict())])
        run = open_run(store, [])  # no strategy registered: the episodes carry their names
        store.add_episode(res, run_id=run)
        store.end_run(run, "finished")
        (ep,) = store.episodes(heavy=True)
    fr = frames(sc, ep)
    # t=0: agent 1 -> A, agent 2 -> B; t=1 re-rank: 1 -> B, 2 -> A (test_simulate's world).
    assert fr[0]["targets"] == {0: 0, 1: 1} and fr[0]["ranked_at"] == 0
    assert fr[1]["targets"] == {0: 1, 1: 0} and fr[1]["rankings"][0][0] == "B"
    assert fr[0]["status"] == {0: "ok", 1: "ok"} and fr[0]["reasoning"] == {}


def test_an_llm_episode_numbers_its_call_rows_in_call_order() -> None:
    """The record keeps the typed model calls; its ``calls`` table rows are made from them."""
    from goalassign.runtime import Runtime

    sc = Scenario.from_cells(5, [[0, 0], [4, 4]], [[2, 1], [3, 3]])
    spec = StrategySpec(policy="llm", template="compact", ranking="once", protocol="negotiate", rounds=1,
                        navigation="llm")
    res = run_strategy(sc, spec, runtime=Runtime(dry_run=True), record_steps=True)
    assert {c.kind for c in res.calls} == {"rank", "message", "move"} and all(c.dry_run for c in res.calls)
    rows = res.call_records()
    assert [c.record for c in rows] == [plain(c.to_record()) for c in res.calls]
    assert [(c.seq, c.agent, c.step, c.status) for c in rows] == \
        [(i, c.agent, c.step, c.status) for i, c in enumerate(res.calls)]

