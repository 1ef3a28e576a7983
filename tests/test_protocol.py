"""Serial dictatorship (index-priority resolution) and the two-round protocol."""

from __future__ import annotations

from typing import Any

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from goalassign.execution import run_episode
from goalassign.policies.base import AgentView, Policy, Ranking
from goalassign.protocol import resolve, serial_dictatorship, targets_array
from goalassign.world import Scenario


@st.composite
def full_rankings(draw: Any) -> list[list[int]]:
    k = draw(st.integers(1, 9))
    return [draw(st.permutations(range(k))) for _ in range(k)]


@given(full_rankings())
@settings(max_examples=300, deadline=None)
def test_full_rankings_assign_every_goal_once(rankings: list[list[int]]) -> None:
    out = serial_dictatorship(rankings)
    assert sorted(out) == list(range(len(rankings)))


@given(full_rankings())
@settings(max_examples=300, deadline=None)
def test_priority_order_is_respected(rankings: list[list[int]]) -> None:
    out = serial_dictatorship(rankings)
    assert out[0] == rankings[0][0]  # agent 1 always gets its first choice
    for i, ranking in enumerate(rankings):
        taken = set(out[:i])
        assert out[i] == next(g for g in ranking if g not in taken)


@given(st.lists(st.lists(st.integers(0, 6), max_size=7, unique=True), min_size=1, max_size=7))
@settings(max_examples=300, deadline=None)
def test_partial_rankings(rankings: list[list[int]]) -> None:
    out = serial_dictatorship(rankings)
    got = [g for g in out if g >= 0]
    assert len(got) == len(set(got))
    for i, ranking in enumerate(rankings):
        taken = {g for g in out[:i] if g >= 0}
        left = [g for g in ranking if g not in taken]
        assert out[i] == (left[0] if left else -1)  # no target when the ranking runs out


@given(full_rankings(), st.randoms(use_true_random=False))
@settings(max_examples=100, deadline=None)
def test_custom_order(rankings: list[list[int]], rnd: Any) -> None:
    order = list(range(len(rankings)))
    rnd.shuffle(order)
    out = serial_dictatorship(rankings, order)
    assert out[order[0]] == rankings[order[0]][0]
    assert sorted(out) == list(range(len(rankings)))


def test_resolve_and_targets_array() -> None:
    res = resolve({4: [0, 1], 2: [0, 2], 7: [0, 1, 2]})
    assert res == {2: 0, 4: 1, 7: 2}  # lower index first, whatever the dict order
    assert targets_array(9, res).tolist() == [-1, -1, 0, -1, 1, -1, -1, 2, -1]
    assert serial_dictatorship([]) == []
    assert serial_dictatorship([[np.int64(1), 0], [1]]) == [1, -1]


class _Recorder(Policy):
    """Every agent asks for goal A; in round 2 it yields to a lower-numbered agent's provisional A."""

    name = "recorder"

    def __init__(self) -> None:
        super().__init__()
        self.calls: list[tuple[int, int, bool]] = []

    def rank(self, view: AgentView) -> Ranking:
        st_ = view.state
        self.calls.append((st_.t, view.index, st_.provisional is not None))
        goals = view.by_distance()
        if st_.provisional is not None:
            lower = {int(st_.provisional[j]) for j in st_.active_agents if j < view.index}
            goals = [g for g in goals if g not in lower] + [g for g in goals if g in lower]
        return Ranking(goals)


def test_two_round_protocol_shows_provisional_choices() -> None:
    sc = Scenario.from_cells(5, [[0, 0], [0, 4]], [[0, 2], [4, 4]])
    pol = _Recorder()
    res = run_episode(sc, pol, execution="static", ranking="once", protocol="two-round", record_steps=True)
    assert pol.calls == [(0, 0, False), (0, 1, False), (0, 0, True), (0, 1, True)]
    step = res.steps[0].to_row()
    assert step["round1"] == {"1": ["A", "B"], "2": ["A", "B"]}
    assert step["provisional"] == {"1": "A", "2": "B"}
    assert step["rankings"] == {"1": ["A", "B"], "2": ["B", "A"]}
    assert res.initial_targets == [0, 1] and res.stats["status_ok"] == 4
    one = run_episode(sc, _Recorder(), execution="static", ranking="once")
    assert one.initial_targets == res.initial_targets


def test_two_round_greedy_equals_one_round() -> None:
    from goalassign import StrategySpec, generate, run_strategy

    for sc in generate("paper", 30, seed=9).scenarios:
        a = run_strategy(sc, StrategySpec(policy="greedy"))
        b = run_strategy(sc, StrategySpec(policy="greedy", protocol="two-round"))
        assert (a.makespan, a.arrivals, a.paths) == (b.makespan, b.arrivals, b.paths)
        assert b.stats["status_ok"] == 2 * a.stats["status_ok"]
