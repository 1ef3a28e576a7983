"""Placement on the largest connected component: no redraws, connected worlds unchanged, the paper's worlds pinned."""

from __future__ import annotations

import hashlib
import json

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
    on_largest_component,
    world_rng,
)
from goalassign.layouts import largest_component
from goalassign.world import Scenario


def _digest(worlds: list[Scenario]) -> str:
    h = hashlib.sha256()
    for w in worlds:
        h.update(json.dumps(w.to_dict(), sort_keys=True).encode())
    return h.hexdigest()


def test_paper_and_lifelong_worlds_are_unchanged() -> None:
    # sha256 of the 100 worlds of seed 0 as the generator wrote them before placement existed (a58ab2c).
    assert _digest(generate("paper", 100, seed=0).scenarios) == (
        "f063912a3a4e77122839f31ec545d3533207a656204df5ba7dcbbff4c1799faf")
    assert _digest(generate("lifelong", 100, seed=0).scenarios) == (
        "c79921cd2a7da196fc2df1f346923a7418d69de7b6bdc2f80f47646a390213cc")
    assert get_preset("paper").placement == "reject"


@pytest.mark.parametrize("seed", [0, 1])
def test_a_draw_that_was_fine_is_byte_identical(seed: int) -> None:
    reject = GeneratorSpec(size=12, agents=(4, 10), obstacles=(30, 50))
    component = reject.model_copy(update={"placement": "component"})
    fine = changed = 0
    for i in range(120):
        old, rejected = generate_one(reject, seed, i)
        new, none = generate_one(component, seed, i)
        assert none == 0 and all_connected(new) and Distances(new).feasible
        assert np.array_equal(new.obstacles, old.obstacles) or rejected > 0
        if rejected == 0:
            fine += 1
            assert json.dumps(new.to_dict()) == json.dumps(old.to_dict())
        else:
            changed += 1
    assert fine > 20 and changed > 20  # both kinds of world occur


def test_only_the_walled_off_agents_and_goals_move() -> None:
    spec = GeneratorSpec(size=16, agents=(12, 12), obstacles=(90, 90), require_reachable=False)
    moved_any = False
    for i in range(40):
        sc, _ = generate_one(spec, 3, i)
        comp = largest_component(sc.obstacles)
        out = on_largest_component(sc, world_rng(99, i))
        cells, new = np.concatenate([sc.agents, sc.goals]), np.concatenate([out.agents, out.goals])
        inside = comp[cells[:, 0], cells[:, 1]]
        assert np.array_equal(new[inside], cells[inside])  # those already in the component stay
        assert comp[new[:, 0], new[:, 1]].all()  # everyone is in it now
        assert len({tuple(c) for c in new.tolist()}) == len(new)  # on distinct cells
        assert np.array_equal(out.obstacles, sc.obstacles)  # the obstacles (and the density) are kept
        moved_any |= not inside.all()
    assert moved_any


def test_two_thousand_agents_on_256_at_20_percent() -> None:
    spec = get_preset("scale-256").model_copy(update={"agents": (2000, 2000)})
    sc, rejected = generate_one(spec, 0, 0)
    assert rejected == 0 and sc.k == 2000 and all_connected(sc)
    assert int(sc.obstacles.sum()) == round(0.2 * 256 * 256)
    again, _ = generate_one(spec, 0, 0)
    assert again == sc  # the same seed, the same world
    with pytest.raises(GenerationError, match="after 3 draws"):  # the paper's rule cannot draw it
        generate_one(spec.model_copy(update={"placement": "reject", "max_attempts": 3}), 0, 0)


def test_component_too_small() -> None:
    blocked = np.zeros((4, 4), dtype=bool)
    blocked[:, 1] = True  # a 4-cell column on the left, a 8-cell block on the right
    sc = Scenario(4, np.array([[0, 0], [1, 0], [2, 0], [3, 0], [0, 2]]),
                  np.array([[1, 2], [2, 2], [3, 2], [0, 3], [1, 3]]), blocked)
    with pytest.raises(GenerationError, match="do not fit in the 8 cells of the largest connected component"):
        on_largest_component(sc, world_rng(0, 0))
