"""Decentralized protocols: exactness against the centralized solvers, message counts, restricted info."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from goalassign import Scenario, StrategySpec, run_strategy
from goalassign.distance import UNREACHABLE, Distances
from goalassign.execution import run_episode
from goalassign.generate import generate
from goalassign.policies import make_policy
from goalassign.policies.base import AgentView
from goalassign.policies.decentralized import Agent, Bus, auction, bottleneck, cbaa
from goalassign.solvers import brute_force, min_sum, optimal


def _matrix(seed: int, n: int, m: int, hi: int = 30, holes: float = 0.0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    D = rng.integers(0, hi, size=(n, m))
    if holes:
        D[rng.random((n, m)) < holes] = UNREACHABLE
    return D


@pytest.mark.parametrize("seed", range(40))
def test_auction_equals_min_sum(seed: int) -> None:
    n = 1 + seed % 9
    D = _matrix(seed, n, n + seed % 3, hi=5 + seed)
    res, messages, rounds = auction(D)
    ref = min_sum(D)
    assert res.feasible and ref.feasible
    assert res.sum_of_costs == ref.sum_of_costs
    assert sorted(res.goal_of.tolist()) == sorted(set(res.goal_of.tolist()))
    assert messages >= n and rounds >= 1


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 7), st.integers(0, 2), st.integers(0, 10_000), st.sampled_from([0.0, 0.3]))
def test_bottleneck_equals_optimal(n: int, extra: int, seed: int, holes: float) -> None:
    D = _matrix(seed, n, n + extra, hi=20, holes=holes)
    res, messages, _ = bottleneck(D)
    ref = optimal(D)
    assert res.feasible == ref.feasible
    if ref.feasible:
        assert (res.makespan, res.sum_of_costs) == (ref.makespan, ref.sum_of_costs)
        assert (res.makespan, res.sum_of_costs) == (brute_force(D).makespan, brute_force(D).sum_of_costs)
        assert messages >= 2 * n


def test_auction_min_sum_with_unreachable_and_infeasible() -> None:
    for seed in range(20):
        D = _matrix(seed, 6, 6, holes=0.3)
        res, _, _ = auction(D)
        ref = min_sum(D)
        assert res.feasible == ref.feasible
        if ref.feasible:
            assert res.sum_of_costs == ref.sum_of_costs
    D = np.array([[1, UNREACHABLE], [2, UNREACHABLE]])  # goal B unreachable for everybody
    assert not auction(D).assignment.feasible
    assert not bottleneck(D).assignment.feasible


def test_auction_given_eps_and_larger_matrices() -> None:
    D = _matrix(7, 60, 60, hi=200)
    assert auction(D).assignment.sum_of_costs == min_sum(D).sum_of_costs
    assert auction(D, eps=0.01).assignment.sum_of_costs == min_sum(D).sum_of_costs
    with pytest.raises(ValueError):
        auction(D, eps=0)


@pytest.mark.parametrize("seed", range(20))
def test_cbaa_full_valid_assignment(seed: int) -> None:
    n = 2 + seed % 8
    D = _matrix(seed, n, n + seed % 2, holes=0.1 if seed % 3 == 0 else 0.0)
    res, messages, rounds = cbaa(D)
    g = res.goal_of.tolist()
    assert all(x >= 0 for x in g) and len(set(g)) == n
    assert messages > 0 and rounds > 0
    # CBAA on a complete network: the globally closest pair is always kept.
    if (D >= 0).all():
        assert min(int(D[i, g[i]]) for i in range(n)) == int(D.min())


def test_bus_and_agent_are_local() -> None:
    bus = Bus()
    bus.broadcast(0, "x")
    bus.broadcast(1, "y")
    assert bus.messages == 2 and bus.deliver() == [(0, "x"), (1, "y")] and bus.rounds == 1
    a = Agent(3, np.array([4, UNREACHABLE, 2]))
    assert a.own_min() == 2 and a.own_max() == 4
    assert set(a.__slots__) == {"index", "row", "_cost", "_base"}  # only the own row and views of it


def _forbid_team_matrix(monkeypatch: pytest.MonkeyPatch) -> list[str]:
    calls: list[str] = []
    original = AgentView.team_matrix

    def spy(self: AgentView) -> np.ndarray:
        calls.append(self.information)
        return original(self)

    monkeypatch.setattr(AgentView, "team_matrix", spy)
    return calls


@pytest.mark.parametrize("policy", ["auction", "cbaa", "bottleneck"])
def test_policies_never_read_team_matrix(policy: str, monkeypatch: pytest.MonkeyPatch) -> None:
    calls = _forbid_team_matrix(monkeypatch)
    worlds = generate("paper", count=8, seed=3).scenarios
    for sc in worlds:
        for info in ("full", "restricted"):
            spec = StrategySpec(policy=policy, information=info, ranking="every-step", execution="reference")
            res = run_strategy(sc, spec)
            assert res.stats["auction_messages"] > 0 and res.stats["auction_rounds"] > 0
            assert "messages" not in res.stats  # that key is protocol negotiate's declarations
    assert calls == []
    # The policy's views are restricted: asking for the team matrix is refused.
    pol = make_policy(StrategySpec(policy=policy))
    assert pol.information == "restricted"


def test_restricted_views_raise() -> None:
    sc = generate("paper", count=1, seed=1).scenarios[0]
    from goalassign.policies.classical import OptimalPolicy

    with pytest.raises(ValueError, match="needs information 'full'"):
        StrategySpec(policy="optimal", information="restricted")
    pol = OptimalPolicy(information="restricted")  # the library refuses the team matrix too
    with pytest.raises(PermissionError):
        run_episode(sc, pol, execution="static", ranking="once")


@pytest.mark.parametrize("seed", range(3))
def test_policies_on_worlds_match_solvers(seed: int) -> None:
    for sc in generate("paper-large", count=5, seed=seed).scenarios:
        d = Distances(sc)
        opt = optimal(d.matrix)
        b = run_strategy(sc, "bottleneck", distances=d)
        assert b.static_makespan == opt.makespan and b.execution == "static"
        assert b.sum_of_costs == opt.sum_of_costs
        a = run_strategy(sc, "auction", distances=d)
        assert a.sum_of_costs == min_sum(d.matrix).sum_of_costs
        c = run_strategy(sc, "cbaa", distances=d)
        assert not c.failed and sorted(c.initial_targets) == list(range(sc.k))


def test_once_runs_protocol_once_every_step_more() -> None:
    sc = Scenario.from_cells(6, [[0, 0], [5, 5], [0, 5]], [[5, 0], [2, 2], [3, 4]])
    once = run_strategy(sc, StrategySpec(policy="auction", execution="reference", ranking="once"))
    every = run_strategy(sc, StrategySpec(policy="auction", execution="reference", ranking="every-step"))
    assert once.stats["protocol_runs"] == 1
    assert every.stats["protocol_runs"] > 1 and every.stats["auction_messages"] > once.stats["auction_messages"]


def test_bench_reports_messages_and_rounds() -> None:
    from goalassign.bench import format_table, run_bench, summarise

    specs = [StrategySpec(policy=p) for p in ("optimal", "greedy", "auction", "cbaa", "bottleneck")]
    rows = run_bench(specs, worlds=6, seed=1, workers=1)
    summaries = {s.name: s for s in summarise(rows, specs)}
    assert summaries["bottleneck"].gap["mean"] == 0.0  # paired gap to Optimal on the static column
    assert summaries["bottleneck"].column == "static"
    assert summaries["auction"].extra["auction_messages"] > 0 and summaries["cbaa"].extra["auction_rounds"] > 0
    assert "auction_messages" not in summaries["greedy"].extra
    text = format_table(list(summaries.values()))
    head = text.splitlines()[0]
    assert "auction_messages/ep" in head and "auction_rounds/ep" in head
    greedy_line = next(line for line in text.splitlines() if line.startswith("greedy"))
    assert " - " in greedy_line


@pytest.mark.parametrize("policy", ["cbaa", "auction", "bottleneck"])
def test_negotiate_counts_declarations_apart_from_the_protocols_messages(policy: str) -> None:
    """Under protocol negotiate, ``messages`` holds the declarations only (one per agent, round and
    ranking step) and ``auction_messages`` the protocol's own broadcasts, the same as without negotiate."""
    for sc in generate("paper", count=6, seed=5).scenarios:
        plain = StrategySpec(policy=policy, execution="reference", ranking="every-step")  # type: ignore[arg-type]
        want = run_strategy(sc, plain, seed=2, record_steps=True)
        talk = StrategySpec(policy=policy, execution="reference", ranking="every-step",  # type: ignore[arg-type]
                            protocol="negotiate", rounds=2)
        got = run_strategy(sc, talk, seed=2)
        asked = sum(len(s.agents) for s in want.steps)  # agents ranking over the episode
        assert got.stats["messages"] == 2 * asked
        assert got.stats["auction_messages"] == want.stats["auction_messages"] > 0
        assert got.stats["auction_rounds"] == want.stats["auction_rounds"] > 0
        assert "messages" not in want.stats
