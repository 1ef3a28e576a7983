"""Dynamic worlds (goalassign.dynamic): hand-worked small worlds for each event kind, today's results without events,
every policy on a task stream (paths checked against the changing world), LLM agents through the oracle server, and
the stats in --json, bench and the store."""

from __future__ import annotations

import csv
import json
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest

import goalassign as ga
from goalassign.cli import main
from goalassign.errors import InputError
from goalassign.events import stream_events
from goalassign.execution import EpisodeOptions, EpisodeResult, run_dynamic
from goalassign.generate import generate_one, get_preset
from goalassign.policies import make_policy
from goalassign.runtime import Runtime
from goalassign.world import goal_label
from oracles import OracleServer

#: A one-row corridor: row 0 free, rows 1-4 walls.
CORRIDOR: dict[str, Any] = {"size": 5, "agents": [[0, 0]], "goals": [[0, 2]],
                            "obstacles": [[r, c] for r in range(1, 5) for c in range(5)]}
DYNAMIC = ("events", "goals_total", "goals_served", "service_mean", "service_max", "throughput_100")


def run(data: dict[str, Any], policy: str = "greedy", **spec: Any) -> EpisodeResult:
    return ga.run_strategy(ga.Scenario.from_dict(data), ga.StrategySpec(policy=policy, **spec),
                           record_steps=True)


def dyn(res: EpisodeResult) -> dict[str, Any]:
    return {k: res.stats[k] for k in DYNAMIC}


def outcome(res: EpisodeResult) -> tuple[Any, ...]:
    return (res.makespan, res.failed, res.collisions, res.paths, res.arrivals, res.finished_on, res.initial_targets,
            res.sum_of_costs)


@pytest.fixture(scope="module")
def lifelong() -> list[ga.Scenario]:
    return [generate_one(get_preset("lifelong"), 0, i)[0] for i in range(12)]


# ------------------------------------------------------------------ hand-worked worlds, one per rule


@pytest.mark.parametrize("ranking", ["every-step", "once"])
def test_add_goal_a_freed_agent_serves_the_new_goal(ranking: str) -> None:
    """Corridor, agent at col 0, goal A at col 2; goal B appears at col 4 at t=1. The agent serves A at t=2, is free
    again (B is unserved and nobody else works) and serves B at t=4: service A 2, B 4 - 1 = 3."""
    res = run({**CORRIDOR, "events": [{"t": 1, "add_goal": [0, 4]}]}, ranking=ranking)
    assert res.paths == [[(0, 0), (0, 1), (0, 2), (0, 3), (0, 4)]]
    assert (res.makespan, res.failed, res.arrivals, res.finished_on, res.sum_of_costs) == (4, False, [4], [1], 5)
    assert dyn(res) == {"events": 1, "goals_total": 2, "goals_served": 2, "service_mean": 2.5, "service_max": 3,
                        "throughput_100": 50.0}
    # Every step ranks every step; once ranks at t=0, at the event (t=1) and when the agent is freed (t=2).
    assert [s.t for s in res.steps] == ([0, 1, 2, 3] if ranking == "every-step" else [0, 1, 2])
    assert res.to_json()["finished_on"] == {"1": "B"} and res.static_makespan is None


def test_a_free_agent_stands_until_the_next_goal_appears() -> None:
    """B appears at t=5, after A was served at t=2: the agent stays on the board (a goal is still to come), stands
    on col 2 for three steps, then serves B at t=7 (service 2)."""
    res = run({**CORRIDOR, "events": [{"t": 5, "add_goal": [0, 4]}]})
    assert res.paths == [[(0, 0), (0, 1), (0, 2), (0, 2), (0, 2), (0, 2), (0, 3), (0, 4)]]
    assert res.makespan == 7 and dyn(res)["service_mean"] == 2.0 and dyn(res)["service_max"] == 2
    assert [s.t for s in res.steps] == [0, 1, 5, 6]  # nothing to rank at t = 2..4


def test_a_goal_added_under_an_agent_is_served_at_once() -> None:
    """Goal B appears at t=0 on the agent's own cell: served at t=0 (service 0); the agent then walks to A."""
    res = run({**CORRIDOR, "goals": [[0, 4]], "events": [{"t": 0, "add_goal": [0, 0]}]})
    assert res.paths == [[(0, 0), (0, 1), (0, 2), (0, 3), (0, 4)]] and res.makespan == 4
    assert dyn(res) == {"events": 1, "goals_total": 2, "goals_served": 2, "service_mean": 2.0, "service_max": 4,
                        "throughput_100": 50.0}


def test_block_makes_the_agent_walk_around() -> None:
    """4x4, agent (0, 0), goal (0, 3). At t=1 the agent is on (0, 1) and (0, 2) is blocked: it goes up row 1 and
    comes down to the goal at t=5 (without the block: t=3)."""
    world = {"size": 4, "agents": [[0, 0]], "goals": [[0, 3]]}
    assert run(world).makespan == 3
    res = run({**world, "events": [{"t": 1, "block": [0, 2]}]})
    assert res.paths == [[(0, 0), (0, 1), (1, 1), (1, 2), (1, 3), (0, 3)]] and res.makespan == 5
    assert dyn(res)["events"] == 1 and dyn(res)["service_mean"] == 5.0


def test_unblock_recomputes_every_field() -> None:
    """As above, and (0, 2) is free again at t=2, when the agent is on (1, 1): down and right tie at distance 2, and
    the reference tie order (up, down, left, right) sends it back down row 0."""
    res = run({"size": 4, "agents": [[0, 0]], "goals": [[0, 3]],
               "events": [{"t": 1, "block": [0, 2]}, {"t": 2, "unblock": [0, 2]}]})
    assert res.paths == [[(0, 0), (0, 1), (1, 1), (0, 1), (0, 2), (0, 3)]] and res.makespan == 5
    assert dyn(res)["events"] == 2


def test_an_agent_on_a_blocked_cell_may_leave_it() -> None:
    """The agent stands on (0, 1) when it is blocked at t=1: it steps on to the goal; nobody may enter the cell."""
    res = run({"size": 3, "agents": [[0, 0]], "goals": [[0, 2]], "events": [{"t": 1, "block": [0, 1]}]})
    assert res.paths == [[(0, 0), (0, 1), (0, 2)]] and res.makespan == 2


def test_a_blocked_goal_waits_until_it_is_unblocked() -> None:
    """Corridor, goal at col 4 blocked at t=1 and unblocked at t=3. Unreachable, it is still the agent's target,
    and an agent whose target no free neighbour can reach stands (the reference rule); once unblocked
    the agent walks there. Service 6."""
    res = run({**CORRIDOR, "goals": [[0, 4]], "events": [{"t": 1, "block": [0, 4]}, {"t": 3, "unblock": [0, 4]}]})
    assert res.paths == [[(0, 0), (0, 1), (0, 1), (0, 1), (0, 2), (0, 3), (0, 4)]]
    assert res.makespan == 6 and dyn(res)["service_max"] == 6


def test_a_goal_blocked_for_good_fails_at_the_step_limit() -> None:
    res = run({**CORRIDOR, "goals": [[0, 4]], "events": [{"t": 1, "block": [0, 4]}]}, max_steps=20)
    assert res.failed and res.makespan == 20 and res.sum_of_costs is None
    assert dyn(res) == {"events": 1, "goals_total": 1, "goals_served": 0, "service_mean": None, "service_max": None,
                        "throughput_100": 0.0}


TWO = {"size": 3, "agents": [[0, 0], [2, 2]], "goals": [[0, 1], [2, 1]]}


def test_remove_agent_its_goal_is_served_by_a_freed_agent() -> None:
    """Agent 2 leaves the board at t=0. Agent 1 serves A at t=1; B is unserved and nobody else works, so agent 1
    is free again and walks to B: (1, 1) at t=2, B at t=3."""
    res = run({**TWO, "events": [{"t": 0, "remove_agent": 2}]})
    assert res.paths == [[(0, 0), (0, 1), (1, 1), (2, 1)], [(2, 2)]]
    assert (res.makespan, res.arrivals, res.finished_on) == (3, [3, None], [1, None])
    assert dyn(res) == {"events": 1, "goals_total": 2, "goals_served": 2, "service_mean": 2.0, "service_max": 3,
                        "throughput_100": 2 * 100 / 3}


def test_removing_an_agent_that_has_left_does_nothing() -> None:
    """Agent 2 serves B at t=1 and leaves the board (as in the reference rules: no goal is left for it); removing
    it at t=1 changes nothing, and the event counts as applied."""
    world = {**TWO, "goals": [[0, 2], [2, 1]]}
    static = run(world)
    res = run({**world, "events": [{"t": 1, "remove_agent": 2}]})
    assert outcome(res)[:6] == outcome(static)[:6] and res.makespan == 2
    assert dyn(res)["events"] == 1 and dyn(res)["goals_served"] == 2


def test_all_agents_removed_is_a_failure() -> None:
    res = run({**TWO, "events": [{"t": 0, "remove_agent": 1}, {"t": 0, "remove_agent": 2}]})
    assert res.failed and res.makespan == 100 and dyn(res)["goals_served"] == 0 and dyn(res)["events"] == 2


def test_two_agents_a_late_goal_goes_to_the_lower_number() -> None:
    """5x5, both agents serve their goals at t=1 and stay (C is still to come, at t=3 on (2, 2), 3 steps from both).
    Agent 1 takes it by priority and reaches it at t=6 (up, up, right: the tie order); agent 2 stands."""
    res = run({"size": 5, "agents": [[0, 0], [4, 4]], "goals": [[0, 1], [4, 3]],
               "events": [{"t": 3, "add_goal": [2, 2]}]})
    assert res.paths == [[(0, 0), (0, 1), (0, 1), (0, 1), (1, 1), (2, 1), (2, 2)], [(4, 4)] + [(4, 3)] * 6]
    assert (res.makespan, res.arrivals, res.finished_on) == (6, [6, 1], [2, 1])
    assert dyn(res) == {"events": 1, "goals_total": 3, "goals_served": 3, "service_mean": 5 / 3, "service_max": 3,
                        "throughput_100": 50.0}


def test_events_at_or_after_the_step_limit_never_happen() -> None:
    """A goal to be added at t=150 with a step limit of 100: never served, a failure; the agent waits for it."""
    res = run({**CORRIDOR, "events": [{"t": 150, "add_goal": [0, 4]}]})
    assert res.failed and res.makespan == 100 and len(res.paths[0]) == 101
    assert dyn(res) == {"events": 0, "goals_total": 2, "goals_served": 1, "service_mean": 2.0, "service_max": 2,
                        "throughput_100": 1.0}
    at_limit = run({**CORRIDOR, "events": [{"t": 10, "add_goal": [0, 4]}]}, max_steps=10)
    assert at_limit.failed and dyn(at_limit)["events"] == 0


def test_dynamic_worlds_run_under_the_reference_execution_only() -> None:
    sc = ga.Scenario.from_dict({**CORRIDOR, "events": [{"t": 1, "add_goal": [0, 4]}]}, name="c")
    with pytest.raises(InputError, match="world c changes during the episode .* execution 'reference' only, not "
                                         "'static'"):
        ga.run_strategy(sc, "optimal")  # optimal runs statically by default
    assert ga.run_strategy(sc, ga.StrategySpec(policy="optimal", execution="reference")).makespan == 4
    with pytest.raises(InputError, match="not 'strict'"):
        ga.run_strategy(sc, ga.StrategySpec(policy="greedy", execution="strict"))


@pytest.mark.parametrize("goals_known", [False, True])
def test_partial_view_a_new_goal_is_learnt_in_view(goals_known: bool) -> None:
    """Corridor, radius 1: the agent serves A at col 3 at t=1 and, free, explores left toward the one cell it has not
    seen (col 0). B appears at col 4 at t=2, behind it and out of view. Goals seen: it never learns of B, sees
    everything it can reach by t=3 and stands: a failure. Goals known: it knows B at once and turns back."""
    res = run({**CORRIDOR, "agents": [[0, 2]], "goals": [[0, 3]], "events": [{"t": 2, "add_goal": [0, 4]}]},
              view_radius=1, goals_known=goals_known, max_steps=8)
    if goals_known:
        assert res.paths == [[(0, 2), (0, 3), (0, 2), (0, 3), (0, 4)]] and res.makespan == 4
        assert dyn(res)["service_max"] == 2
    else:
        assert res.paths == [[(0, 2), (0, 3), (0, 2), (0, 1)] + [(0, 1)] * 5]
        assert res.failed and dyn(res)["goals_served"] == 1


def test_partial_view_a_block_is_learnt_in_view() -> None:
    """Radius 1, goals known. 4x4: the agent on (0, 1) sees (0, 2) blocked at t=1 and walks around it, as with full
    information. 5x5: (0, 3) is blocked at t=1, out of view; the agent walks on to (0, 2), sees it there and turns
    up a step later than the agent that knows (same makespan, another path)."""
    world = {"size": 4, "agents": [[0, 0]], "goals": [[0, 3]]}
    seen = run({**world, "events": [{"t": 1, "block": [0, 2]}]}, view_radius=1, goals_known=True)
    assert seen.paths == [[(0, 0), (0, 1), (1, 1), (1, 2), (1, 3), (0, 3)]]
    wide = {"size": 5, "agents": [[0, 0]], "goals": [[0, 4]], "events": [{"t": 1, "block": [0, 3]}]}
    late = run(wide, view_radius=1, goals_known=True)
    assert late.paths == [[(0, 0), (0, 1), (0, 2), (1, 2), (1, 3), (1, 4), (0, 4)]]
    assert run(wide).paths == [[(0, 0), (0, 1), (1, 1), (1, 2), (1, 3), (1, 4), (0, 4)]]


def test_a_view_radius_of_n_is_full_information_in_dynamic_worlds(lifelong: list[ga.Scenario]) -> None:
    for w in lifelong[:12]:
        for ranking in ("every-step", "once"):
            full = ga.run_strategy(w, ga.StrategySpec(policy="greedy", ranking=ranking))
            for goals_known in (False, True):
                view = ga.run_strategy(w, ga.StrategySpec(policy="greedy", ranking=ranking,
                                                          view_radius=w.size, goals_known=goals_known))
                assert outcome(view) == outcome(full) and dyn(view) == dyn(full), (w.name, ranking)


# ------------------------------------------------------------------ no events: exactly today's results


@pytest.fixture(scope="module")
def paper_worlds() -> list[tuple[ga.Scenario, ga.Distances]]:
    return [(w, ga.Distances(w)) for w in ga.generate("paper", count=100, seed=0).scenarios]


@pytest.mark.parametrize("ranking", ["every-step", "once"])
@pytest.mark.parametrize("policy", ["greedy", "optimal", "min-sum", "random", "auction"])
def test_without_events_the_dynamic_loop_is_todays_simulation(paper_worlds: Any, policy: str, ranking: str) -> None:
    """The dynamic loop, given no events, equals the reference simulation world by world (the compiled kernel
    for the classical policies): the rules between events are the reference ones."""
    spec = ga.StrategySpec(policy=policy, ranking=ranking, execution="reference")
    for w, d in paper_worlds:
        res = run_dynamic(w, make_policy(spec, None), EpisodeOptions(ranking=ranking), distances=d)  # type: ignore[arg-type]
        ref = ga.run_strategy(w, spec, distances=d)
        assert outcome(res)[:6] == outcome(ref)[:6], (w.name, policy, ranking)
        if not ref.failed:
            assert dyn(res)["goals_served"] == dyn(res)["goals_total"] == w.k


def test_events_after_the_end_and_an_empty_list_change_nothing(paper_worlds: Any) -> None:
    """``events: []`` is the static world; a block at the very step the episode ends never happens, and the
    episode is today's in every path and arrival."""
    for w, d in paper_worlds[:40]:
        ref = ga.run_strategy(w, "greedy", distances=d)
        empty = ga.Scenario.from_dict({**w.to_dict(), "events": []})
        assert outcome(ga.run_strategy(empty, "greedy", distances=d)) == outcome(ref)
        free = next((r, c) for r in range(w.size) for c in range(w.size) if not w.obstacles[r, c])
        late = replace(w, events=(ga.Scenario.from_dict({**w.to_dict(), "events": [
            {"t": ref.makespan, "block": list(free)}]}).events))
        res = ga.run_strategy(late, "greedy", distances=d)
        assert outcome(res)[:6] == outcome(ref)[:6] and dyn(res)["events"] == 0, w.name


# ------------------------------------------------------------------ task streams, every policy


def check_paths(sc: ga.Scenario, res: EpisodeResult) -> None:
    """Every move is one step onto a cell that is free in the world of that step, and no two agents on the board
    share a cell."""
    events = list(sc.events)
    blocked = sc.obstacles.copy()
    horizon = max(len(p) for p in res.paths)
    for t in range(horizon - 1):
        for ev in [e for e in events if e.t == t]:
            if ev.kind in ("block", "unblock"):
                assert ev.cell is not None
                blocked[ev.cell] = ev.kind == "block"
        on = [p[t] for p in res.paths if len(p) > t]
        assert len(on) == len(set(on)), (sc.name, t)
        for p in res.paths:
            if len(p) > t + 1:
                (r0, c0), (r1, c1) = p[t], p[t + 1]
                assert abs(r0 - r1) + abs(c0 - c1) <= 1
                assert (r0, c0) == (r1, c1) or not blocked[r1, c1], (sc.name, t, p[t + 1])


@pytest.mark.parametrize("policy", ["greedy", "optimal", "min-sum", "random", "auction", "cbaa", "bottleneck"])
@pytest.mark.parametrize("ranking", ["every-step", "once"])
def test_every_policy_runs_a_task_stream(lifelong: list[ga.Scenario], policy: str, ranking: str) -> None:
    """More goals than agents, then more agents than goals: every policy serves the stream by the rules, and the
    stats add up."""
    spec = ga.StrategySpec(policy=policy, ranking=ranking, execution="reference", max_steps=200)
    served = 0
    for w in lifelong:
        res = ga.run_strategy(w, spec, seed=3)
        check_paths(w, res)
        st = dyn(res)
        assert st["goals_total"] == w.k + 20 and st["events"] <= 20
        assert st["goals_served"] == st["goals_total"] or res.failed
        if not res.failed:
            assert res.makespan == max(a for a in res.arrivals if a is not None) and st["events"] == 20
            assert res.sum_of_costs == pytest.approx(st["service_mean"] * st["goals_served"])
            assert st["throughput_100"] == pytest.approx(100 * st["goals_served"] / res.makespan)
        served += st["goals_served"]
    assert served > 0


def test_a_dynamic_world_with_block_and_remove_events_keeps_every_rule(lifelong: list[ga.Scenario]) -> None:
    """A stream plus blocks, unblocks and a removal on paper worlds: the paths respect the changing world."""
    for w in lifelong[:6]:
        free = [(r, c) for r in range(w.size) for c in range(w.size) if not w.obstacles[r, c]
                and (r, c) not in {tuple(x) for x in w.agents.tolist()}
                and (r, c) not in {e.cell for e in w.events}]
        extra = [{"t": 3, "block": list(free[0])}, {"t": 3, "block": list(free[1])}, {"t": 9, "unblock": list(free[0])},
                 {"t": 12, "remove_agent": w.k}]
        data = w.to_dict()
        merged = sorted(data["events"] + extra, key=lambda e: e["t"])
        sc = ga.Scenario.from_dict({**data, "events": merged})
        for policy in ("greedy", "optimal"):
            res = ga.run_strategy(sc, ga.StrategySpec(policy=policy, execution="reference", max_steps=150))
            check_paths(sc, res)
            assert len(res.paths[w.k - 1]) <= 13  # removed at t=12


def test_a_strategy_stream_is_the_seeded_stream_of_the_episode(paper_worlds: Any) -> None:
    """stream_goals adds poisson_stream(world, goals, rate, episode seed): the same as writing those events in the
    file, the same stream for every strategy on a world, another one for another seed."""
    for w, d in paper_worlds[:10]:
        spec = ga.StrategySpec(policy="greedy", stream_goals=8, stream_rate=1.0)
        res = ga.run_strategy(w, spec, seed=11, distances=d)
        written = replace(w, events=stream_events(w, 8, 1.0, 11))
        assert outcome(ga.run_strategy(written, "greedy", seed=11, distances=d)) == outcome(res)
        assert dyn(res)["goals_total"] == w.k + 8
        assert outcome(ga.run_strategy(w, spec, seed=11, distances=d)) == outcome(res)  # deterministic
        cell = ga.Distances(w, layout="cell")  # the layout the compiled greedy prefers: the same episode
        assert outcome(ga.run_strategy(w, spec, seed=11, distances=cell)) == outcome(res)
    other = [outcome(ga.run_strategy(w, ga.StrategySpec(policy="greedy", stream_goals=8), seed=12, distances=d))
             for w, d in paper_worlds[:10]]
    assert other != [outcome(ga.run_strategy(w, ga.StrategySpec(policy="greedy", stream_goals=8), seed=11,
                                             distances=d)) for w, d in paper_worlds[:10]]


def test_lifelong_results_are_pinned(lifelong: list[ga.Scenario]) -> None:
    """Greedy on the first lifelong worlds (seed 0): the same numbers on any machine."""
    got = [(r.makespan, r.stats["goals_served"], r.stats["service_max"])
           for r in (ga.run_strategy(w, "greedy") for w in lifelong[:3])]
    assert got == [(57, 26, 35), (55, 24, 36), (83, 26, 53)]


# ------------------------------------------------------------------ LLM agents


@pytest.fixture(scope="module")
def oracle() -> Iterator[OracleServer]:
    s = OracleServer("greedy")
    yield s
    s.close()


def test_llm_agents_on_a_task_stream_equal_greedy(lifelong: list[ga.Scenario], oracle: OracleServer,
                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    """The greedy oracle reads the prompt's distance table, goal letters beyond the agent count included: the LLM
    row equals Greedy world by world, and every call's prompt shows the goals that have appeared, not the ones to
    come."""
    monkeypatch.setenv("NO_PROXY", "127.0.0.1,localhost")
    for template in ("paper", "compact"):
        for w in lifelong[:4]:
            spec = ga.StrategySpec(policy="llm", base_url=oracle.url, model="oracle", max_retries=0, template=template)
            res = ga.run_strategy(w, spec, runtime=Runtime(use_cache=False))
            ref = ga.run_strategy(w, "greedy")
            assert outcome(res) == outcome(ref) and dyn(res) == dyn(ref), (template, w.name)
            assert res.stats["status_ok"] == len(res.calls) > 0
            if template != "compact":
                continue
            shown: set[int] = set()
            for call in res.calls:  # compact lists the free goals as "B at (12, 1)"
                prompt = call.messages[0]["content"]
                appeared = w.k + sum(e.t <= call.step for e in w.events)
                assert f" {goal_label(appeared)} at (" not in prompt  # the next goal to come is not shown
                shown |= {g for g in range(appeared) if f" {goal_label(g)} at (" in prompt}
            assert max(shown) >= w.k + 10  # letters well beyond the agent count


def test_llm_agents_with_a_full_view_on_a_task_stream_equal_greedy(lifelong: list[ga.Scenario], oracle: OracleServer,
                                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    """The prompts come from each agent's own view; with a radius of N the view is the world, so the oracle's LLM
    row still equals Greedy."""
    monkeypatch.setenv("NO_PROXY", "127.0.0.1,localhost")
    for w in lifelong[:2]:
        spec = ga.StrategySpec(policy="llm", base_url=oracle.url, model="oracle", max_retries=0, template="compact",
                               view_radius=w.size)
        res = ga.run_strategy(w, spec, runtime=Runtime(use_cache=False))
        assert outcome(res) == outcome(ga.run_strategy(w, "greedy")), w.name


def test_llm_prompt_letters_beyond_z() -> None:
    """Thirty goals on a world of two agents: the dry-run prompts letter them up to AD."""
    sc = ga.Scenario.from_dict({"size": 8, "agents": [[0, 0], [7, 7]], "goals": [[0, 7], [7, 0]],
                                "events": [{"t": 0, "add_goal": [r, c]} for r in range(1, 7) for c in range(5)][:28]})
    res = ga.run_strategy(sc, ga.StrategySpec(policy="llm", template="paper", ranking="once", max_steps=3),
                          runtime=Runtime(dry_run=True))
    prompt = res.calls[0].messages[0]["content"]
    assert "AD" in prompt and "AB" in prompt and res.stats["goals_total"] == 30


# ------------------------------------------------------------------ stats reach --json, bench and the store


def test_stats_in_simulate_json_and_bench_csv(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    folder = tmp_path / "w"
    with pytest.raises(SystemExit) as info:
        main(["generate", "--preset", "lifelong", "--count", "2", "--out", str(folder)])
    assert info.value.code in (0, None)
    capsys.readouterr()
    with pytest.raises(SystemExit) as info:
        main(["simulate", str(folder / "w00000.yaml"), "--strategy", "greedy", "--json"])
    rec = json.loads(capsys.readouterr().out)
    assert {k: rec[k] for k in DYNAMIC} == dyn(ga.run_strategy(ga.load_scenario(folder / "w00000.yaml"), "greedy"))
    with pytest.raises(SystemExit) as info:
        main(["simulate", str(folder / "w00000.yaml"), "--strategy", "optimal"])
    err = capsys.readouterr().err
    assert info.value.code == 2 and len(err.strip().splitlines()) == 1 and "execution 'reference' only" in err
    with pytest.raises(SystemExit) as info:
        main(["bench", "--preset", "paper", "--worlds", "3", "--strategies", "greedy,optimal", "--stream-goals", "6",
              "--stream-rate", "2", "--workers", "1", "--out", str(tmp_path / "b")])
    assert info.value.code in (0, None)
    rows = list(csv.DictReader((tmp_path / "b" / "episodes.csv").open()))
    assert len(rows) == 6 and all(int(r["goals_total"]) == int(r["agents"]) + 6 for r in rows)
    assert all(r["execution"] == "reference" for r in rows)
    with pytest.raises(SystemExit) as info:
        main(["bench", "--preset", "paper", "--worlds", "2", "--stream-rate", "2"])
    assert info.value.code == 2 and "stream_rate applies only with stream_goals" in capsys.readouterr().err


def test_stats_in_the_store(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    exp = tmp_path / "exp.yaml"
    exp.write_text(f"title: lifelong\nworlds: {{preset: lifelong, count: 2}}\nout: {tmp_path / 'runs'}\n"
                   "strategies:\n  - {name: Greedy, policy: greedy}\n"
                   "  - {name: 'Greedy, 5 more', policy: greedy, stream_goals: 5, stream_rate: 1.0}\n")
    with pytest.raises(SystemExit) as info:
        main(["run", str(exp), "--executor", "inline"])
    assert info.value.code in (0, None), capsys.readouterr()
    with pytest.raises(SystemExit) as info:
        main(["export", str(tmp_path / "runs")])
    assert info.value.code in (0, None)
    rows = list(csv.DictReader((tmp_path / "runs" / "episodes.csv").open()))
    totals = {(r["strategy"], r["world"]): int(r["goals_total"]) for r in rows}
    worlds = {w.name: w for w in (generate_one(get_preset("lifelong"), 0, i)[0] for i in range(2))}
    assert totals == {**{("Greedy", n): w.k + 20 for n, w in worlds.items()},
                      **{("Greedy, 5 more", n): w.k + 25 for n, w in worlds.items()}}
    assert all(r["service_mean"] not in ("", None) for r in rows)
