"""Greedy.rank_many (vectorised for large steps) gives exactly Greedy.rank's rankings."""

from __future__ import annotations

import numpy as np
import pytest

from goalassign.distance import Distances
from goalassign.execution import run_episode
from goalassign.generate import GeneratorSpec, generate_one
from goalassign.policies.base import AgentView, EpisodeState
from goalassign.policies.classical import Greedy


def _state(seed: int) -> EpisodeState:
    spec = GeneratorSpec(size=24, agents=(90, 120), obstacles=None, density=0.3, require_reachable=False)
    sc, _ = generate_one(spec, seed, 0)
    rng = np.random.default_rng(seed)
    k = sc.k
    active = rng.random(k) < 0.8
    remaining = sorted(rng.choice(k, size=int(active.sum()), replace=False).tolist())
    free = np.argwhere(~sc.obstacles)
    positions = free[rng.choice(len(free), size=k, replace=False)]
    return EpisodeState(sc, Distances(sc), 3, positions, active, remaining, np.full(k, -1))


@pytest.mark.parametrize("seed", range(6))
def test_rank_many_equals_rank(seed: int) -> None:
    st = _state(seed)
    views = [AgentView(int(i), st) for i in np.nonzero(st.active)[0]]
    g = Greedy()
    assert len(views) * len(st.remaining) >= Greedy.VECTOR_MIN  # the vectorised path runs
    assert (st.matrix() == -1).any()  # unreachable goals (ranked last) are part of the check
    fast = [r.goals for r in g.rank_many(views)]
    slow = [g.rank(v).goals for v in views]
    assert fast == slow
    assert all(isinstance(x, int) for x in fast[0])


def test_episodes_identical(monkeypatch: pytest.MonkeyPatch) -> None:
    spec = GeneratorSpec(size=40, agents=(80, 80), obstacles=None, density=0.2)
    sc, _ = generate_one(spec, 1, 0)
    # record_steps keeps both runs on the Python step loop (the compiled kernel would bypass rank_many)
    vec = run_episode(sc, Greedy(), max_steps=300, record_steps=True)
    monkeypatch.setattr(Greedy, "VECTOR_MIN", 10**12)
    ref = run_episode(sc, Greedy(), max_steps=300, record_steps=True)
    assert (vec.makespan, vec.paths, vec.finished_on, vec.collisions) == (
        ref.makespan, ref.paths, ref.finished_on, ref.collisions)
