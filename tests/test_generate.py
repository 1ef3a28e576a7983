"""Seeded generator: the same worlds on every machine and process; the paper preset; rejection."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from goalassign.distance import Distances
from goalassign.generate import (
    GenerationError,
    GeneratorSpec,
    all_connected,
    generate,
    generate_one,
    get_preset,
)
from goalassign.world import Scenario

DIGEST_SCRIPT = """
import hashlib, json
from goalassign.generate import generate
worlds = generate("paper", 30, seed=0).scenarios
print(hashlib.sha256(json.dumps([w.to_dict() for w in worlds]).encode()).hexdigest())
"""


def _digest(worlds: list[Scenario]) -> str:
    return hashlib.sha256(json.dumps([w.to_dict() for w in worlds]).encode()).hexdigest()


def test_same_worlds_in_another_process() -> None:
    here = _digest(generate("paper", 30, seed=0).scenarios)
    hashseed = "12345" if os.environ.get("PYTHONHASHSEED") != "12345" else "54321"
    env = dict(os.environ, PYTHONHASHSEED=hashseed)
    out = subprocess.run([sys.executable, "-c", DIGEST_SCRIPT], env=env, capture_output=True,
                         text=True, check=True, timeout=120)
    assert out.stdout.strip() == here


def test_pinned_values_of_seed_0() -> None:
    """A change of random stream (numpy, drawing order, preset) shows up here."""
    sc, rejected = generate_one(get_preset("paper"), 0, 0)
    assert rejected == 0 and sc.name == "w00000"
    assert sc.agents.tolist() == [[19, 14], [3, 9], [0, 13], [0, 8], [14, 18], [5, 12]]
    assert sc.goals.tolist() == [[0, 15], [12, 1], [3, 4], [18, 4], [4, 18], [5, 19]]
    assert len(sc.obstacle_cells) == 25 and sc.obstacle_cells[:3] == [(0, 1), (0, 6), (1, 7)]
    sc1, _ = generate_one(get_preset("paper"), 0, 1)
    assert sc1.agents.tolist() == [[0, 1], [18, 8], [6, 4], [10, 3]]
    assert len(sc1.obstacle_cells) == 29
    sc2, _ = generate_one(get_preset("paper"), 0, 2)
    assert sc2.goals.tolist()[0] == [2, 5] and len(sc2.obstacle_cells) == 16


def test_world_i_independent_of_count_and_seeded() -> None:
    few = generate("paper", 5, seed=3).scenarios
    many = generate("paper", 40, seed=3).scenarios
    assert all(a == b for a, b in zip(few, many, strict=False))
    assert generate("paper", 5, seed=4).scenarios[0] != few[0]
    assert [w.meta["index"] for w in many] == list(range(40))
    assert {w.meta["seed"] for w in many} == {3}


def test_paper_preset_distribution() -> None:
    rep = generate("paper", 400, seed=11)
    ks, obs = set(), set()
    for sc in rep.scenarios:
        assert sc.size == 20
        assert 2 <= sc.k <= 6 and 15 <= int(sc.obstacles.sum()) <= 30
        cells = {tuple(c) for c in sc.agents.tolist()} | {tuple(c) for c in sc.goals.tolist()}
        assert len(cells) == 2 * sc.k and not any(sc.obstacles[r, c] for r, c in cells)
        assert Distances(sc).feasible
        ks.add(sc.k)
        obs.add(int(sc.obstacles.sum()))
    assert ks == {2, 3, 4, 5, 6}
    assert min(obs) <= 16 and max(obs) >= 29


def test_rejection_is_counted_and_optional() -> None:
    tight = GeneratorSpec(size=6, agents=(3, 4), obstacles=(10, 14))
    rep = generate(tight, 60, seed=2)
    assert rep.rejected > 0
    assert rep.rejected == sum(w.meta["rejected"] for w in rep.scenarios)
    assert all(Distances(w).feasible for w in rep.scenarios)
    loose = tight.model_copy(update={"require_reachable": False})
    kept = generate(loose, 60, seed=2)
    assert kept.rejected == 0
    assert not all(Distances(w).feasible for w in kept.scenarios)


def test_all_connected_matches_distances() -> None:
    spec = GeneratorSpec(size=7, agents=(2, 5), obstacles=(8, 20), require_reachable=False)
    for sc in generate(spec, 200, seed=5).scenarios:
        assert all_connected(sc) == Distances(sc).feasible


def test_generation_error_and_bad_specs() -> None:
    # 2x2 grid, one agent, one goal, two obstacles: unreachable whenever agent and goal are diagonal.
    corner = GeneratorSpec(size=2, agents=(1, 1), obstacles=(2, 2), max_attempts=1)
    with pytest.raises(GenerationError, match="after 1 draws"):
        generate(corner, 30, seed=0)
    with pytest.raises(ValueError, match="do not fit"):
        GeneratorSpec(size=3, agents=(5, 5), obstacles=(0, 0))
    with pytest.raises(ValueError):
        GeneratorSpec(agents=(3, 2))
    with pytest.raises(ValueError, match="'obstacles' .* or 'density'"):
        GeneratorSpec(obstacles=None)  # neither: the draw has no obstacle count
    with pytest.raises(ValueError, match="unknown preset"):
        get_preset("nope")


def test_density_preset_counts() -> None:
    sc = generate("dense", 3, seed=0).scenarios[0]
    assert int(sc.obstacles.sum()) == round(0.3 * 400)
    assert np.array_equal(sc.obstacles, generate("dense", 1, seed=0).scenarios[0].obstacles)
