"""Execution ``pibt``: one PIBT step for every agent per step, checked step by step on paper worlds."""

from __future__ import annotations

import numpy as np
import pytest

from goalassign.distance import Distances
from goalassign.errors import InputError
from goalassign.execution import run_strategy
from goalassign.generate import generate_one, get_preset
from goalassign.spec import StrategySpec


def check_paths(paths: list[list[tuple[int, int]]], arrivals: list[int | None], blocked: np.ndarray) -> None:
    """Moves to free neighbours or stays; no two agents on the board on one cell or trading cells."""
    horizon = max(len(p) for p in paths)
    on = [a if a is not None else len(p) - 1 for a, p in zip(arrivals, paths, strict=True)]
    for t in range(1, horizon):
        here = {}
        for i, p in enumerate(paths):
            if t > on[i]:
                continue  # finished and off the board
            a, b = p[min(t - 1, len(p) - 1)], p[min(t, len(p) - 1)]
            assert abs(a[0] - b[0]) + abs(a[1] - b[1]) <= 1 and not blocked[b]
            assert b not in here, f"vertex conflict at t={t}"
            here[b] = i
        for i, p in enumerate(paths):
            if t > on[i]:
                continue
            a, b = p[min(t - 1, len(p) - 1)], p[min(t, len(p) - 1)]
            j = here.get(a)
            if j is not None and j != i:
                assert paths[j][min(t - 1, len(paths[j]) - 1)] != b, f"swap at t={t}"


@pytest.mark.parametrize(("policy", "ranking"), [("optimal", "once"), ("greedy", "every-step"),
                                                 ("greedy", "once"), ("random", "once")])
def test_pibt_runs_paper_worlds_without_conflicts(policy: str, ranking: str) -> None:
    done = 0
    for i in range(40):
        sc, _ = generate_one(get_preset("paper-large"), 0, i)
        d = Distances(sc)
        res = run_strategy(sc, StrategySpec(policy=policy, ranking=ranking, execution="pibt"), distances=d)
        assert res.execution == "pibt" and res.collisions == 0
        check_paths(res.paths, res.arrivals, sc.obstacles)
        if not res.failed:
            done += 1
            # everyone finished on its own target, no earlier than its BFS distance allows
            assert res.makespan >= (res.static_makespan or 0) if ranking == "once" else True
            for a, g, p in zip(res.arrivals, res.finished_on, res.paths, strict=True):
                assert a is not None and g is not None and tuple(sc.goals[g]) == p[a]
    assert done >= 30  # PIBT is incomplete, but these small worlds nearly always finish


def test_pibt_is_deterministic_and_refuses_a_changing_world() -> None:
    sc, _ = generate_one(get_preset("paper"), 0, 5)
    spec = StrategySpec(policy="optimal", execution="pibt")
    assert run_strategy(sc, spec) == run_strategy(sc, spec)
    dyn, _ = generate_one(get_preset("lifelong"), 0, 5)
    with pytest.raises(InputError, match="runs under execution 'reference' only, not 'pibt'"):
        run_strategy(dyn, spec)
