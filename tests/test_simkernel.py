"""The compiled reference simulation (goalassign.simkernel) against the Python step loop, world by world.

A run that records its steps always takes the Python path (``episode.step_reference``),
so the same strategy with and without ``record_steps`` compares the two implementations.
"""

from __future__ import annotations

from typing import Any

import pytest

from goalassign import StrategySpec, generate, run_strategy
from goalassign.distance import Distances
from goalassign.execution import kernel as simkernel
from goalassign.generate import GeneratorSpec
from goalassign.policies import make_policy
from goalassign.world import Scenario

#: (policy, ranking, lost_target) of every strategy the kernels cover.
COVERED = [
    ("greedy", "every-step", None),
    ("optimal", "every-step", None),
    ("min-sum", "every-step", None),
    ("greedy", "once", "stand"),
    ("greedy", "once", "walk"),
    ("optimal", "once", "stand"),
    ("optimal", "once", "walk"),
    ("min-sum", "once", "stand"),
    ("min-sum", "once", "walk"),
    ("random", "once", "stand"),
    ("random", "once", "walk"),
]


def _spec(policy: str, ranking: str, lost: str | None, **kw: Any) -> StrategySpec:
    return StrategySpec(policy=policy, ranking=ranking, execution="reference", lost_target=lost, **kw)


def _same(sc: Scenario, spec: StrategySpec, dist: Distances, seed: int = 7) -> None:
    policy = make_policy(spec)
    assert simkernel.covers(policy, "reference", spec.resolved_ranking(), spec.protocol, False)
    assert not simkernel.covers(policy, "reference", spec.resolved_ranking(), spec.protocol, True)
    fast = run_strategy(sc, spec, distances=dist, seed=seed)
    plain = run_strategy(sc, spec, distances=dist, seed=seed, record_steps=True)
    where = (sc.name, spec.policy, spec.ranking, spec.lost_target)
    assert fast.paths == plain.paths, where
    assert (fast.makespan, fast.failed, fast.collisions) == (plain.makespan, plain.failed, plain.collisions), where
    assert fast.arrivals == plain.arrivals and fast.finished_on == plain.finished_on, where
    assert fast.initial_targets == plain.initial_targets and fast.sum_of_costs == plain.sum_of_costs, where
    assert fast.stats == plain.stats, where  # status counts included
    assert fast.to_json(paths=True) == plain.to_json(paths=True), where


def test_paper_worlds_every_covered_strategy() -> None:
    worlds = generate("paper", 2000, seed=11).scenarios
    failures = collisions = 0
    for w, sc in enumerate(worlds):
        dist = Distances(sc)
        for policy, ranking, lost in COVERED:
            if lost is not None and (lost == "stand") != (w % 2 == 0):
                continue  # rank once: "stand" on even worlds, "walk" on odd ones (1,000 worlds each)
            _same(sc, _spec(policy, ranking, lost), dist)
        r = run_strategy(sc, _spec("greedy", "once", "stand"), distances=dist)
        failures += r.failed
        collisions += r.collisions
    # The worlds exercise what the kernels must get right: lost targets, failures and collisions.
    assert failures > 0 and collisions > 0


@pytest.mark.parametrize("preset", ["dense", "paper-large", "rooms-32", "warehouse-64"])
def test_other_presets(preset: str) -> None:
    for sc in generate(preset, 12, seed=5).scenarios:
        dist = Distances(sc)
        for policy, ranking, lost in COVERED:
            _same(sc, _spec(policy, ranking, lost, max_steps=300), dist)


def test_scale_worlds() -> None:
    spec = GeneratorSpec(size=64, agents=(150, 150), obstacles=None, density=0.2)
    for sc in generate(spec, 2, seed=0).scenarios:
        dist = Distances(sc)
        for policy, ranking, lost in COVERED:
            _same(sc, _spec(policy, ranking, lost, max_steps=150), dist)


def test_unreachable_goals_and_boxed_in_agents() -> None:
    # Agent 1 walled in at (0,0); goal B unreachable for agent 1; agent 3 can reach only A and C.
    spec = GeneratorSpec(size=8, agents=(3, 6), obstacles=(10, 25), require_reachable=False)
    for sc in generate(spec, 150, seed=2).scenarios:
        dist = Distances(sc)
        for policy, ranking, lost in COVERED:
            _same(sc, _spec(policy, ranking, lost, max_steps=40), dist)


def test_what_is_not_covered_stays_on_the_python_path() -> None:
    sc = generate("paper", 1, seed=0).scenarios[0]
    for spec, execution in [
        (_spec("greedy", "every-step", None, protocol="two-round"), "reference"),
        (_spec("random", "every-step", None), "reference"),
        (StrategySpec(policy="greedy", execution="strict"), "strict"),
        (StrategySpec(policy="auction", ranking="once"), "reference"),
        (StrategySpec(policy="greedy", information="restricted"), "static"),
    ]:
        policy = make_policy(spec)
        assert not simkernel.covers(policy, execution, spec.resolved_ranking(), spec.protocol, False), spec
    # Optimal re-ranked under restricted information would read the team matrix: the Python path refuses.
    policy = make_policy(StrategySpec(policy="greedy", information="restricted"))
    assert simkernel.covers(policy, "reference", "every-step", "one-round", False)
    r = run_strategy(sc, StrategySpec(policy="greedy", information="restricted"), distances=Distances(sc))
    assert r.makespan == run_strategy(sc, StrategySpec(policy="greedy")).makespan


def test_kernel_t0_targets_under_every_execution(monkeypatch: pytest.MonkeyPatch) -> None:
    # simkernel.first_targets replaces the policy's t=0 ranking for greedy/optimal/min-sum whatever
    # the execution; ENABLED=False is the Python path without step records.
    for sc in generate("paper-large", 30, seed=4).scenarios:
        dist = Distances(sc)
        for policy in ("greedy", "optimal", "min-sum"):
            for execution in ("static", "strict", "reference"):
                spec = StrategySpec(policy=policy, execution=execution)
                fast = run_strategy(sc, spec, distances=dist)
                monkeypatch.setattr(simkernel, "ENABLED", False)
                plain = run_strategy(sc, spec, distances=dist)
                monkeypatch.setattr(simkernel, "ENABLED", True)
                assert fast.to_json(paths=True) == plain.to_json(paths=True), (sc.name, policy, execution)
                assert fast.paths == plain.paths
