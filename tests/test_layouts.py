"""Structured layouts: deterministic, connected, agents and goals on free cells."""

from __future__ import annotations

import numpy as np
import pytest

from goalassign.distance import Distances
from goalassign.generate import (
    PRESETS,
    GenerationError,
    GeneratorSpec,
    all_connected,
    generate_one,
    world_rng,
)
from goalassign.layouts import draw_layout, largest_component, maze_obstacles, rooms_obstacles

LAYOUT_PRESETS = ["maze-32", "rooms-32", "warehouse-64"]


@pytest.mark.parametrize("preset", LAYOUT_PRESETS)
def test_deterministic(preset: str) -> None:
    spec = PRESETS[preset]
    a, _ = generate_one(spec, 7, 3)
    b, _ = generate_one(spec, 7, 3)
    c, _ = generate_one(spec, 7, 4)
    assert a == b
    assert a != c


@pytest.mark.parametrize("preset", LAYOUT_PRESETS)
def test_connected_and_valid(preset: str) -> None:
    spec = PRESETS[preset]
    for i in range(5):
        sc, rejected = generate_one(spec, 0, i)
        assert rejected == 0  # placement in the largest component never needs a redraw
        assert spec.agents[0] <= sc.k <= spec.agents[1]
        assert Distances(sc).feasible and all_connected(sc)
        free = ~sc.obstacles
        # every free cell is in one component: nothing free is unreachable
        assert np.array_equal(largest_component(sc.obstacles), free)
        assert not sc.obstacles[sc.agents[:, 0], sc.agents[:, 1]].any()
        assert not sc.obstacles[sc.goals[:, 0], sc.goals[:, 1]].any()


def test_maze_is_a_perfect_maze() -> None:
    blocked = maze_obstacles(21, world_rng(0, 0))
    free = ~blocked
    assert free[1::2, 1::2].all()  # every passage cell is open
    assert not free[0].any() and not free[:, 0].any()
    # a spanning tree of the 10x10 passage cells: edges = nodes - 1
    nodes = int(free.sum())
    edges = int((free[1:, :] & free[:-1, :]).sum() + (free[:, 1:] & free[:, :-1]).sum())
    assert edges == nodes - 1
    assert largest_component(blocked).sum() == nodes


def test_rooms_have_doors_and_walls() -> None:
    blocked = rooms_obstacles(32, world_rng(1, 0))
    assert blocked[6].sum() < 32 and blocked[6].sum() > 20  # a wall row with some doors
    assert largest_component(blocked).sum() == (~blocked).sum()


@pytest.mark.parametrize("size", [5, 8, 9, 17, 28, 33])
def test_odd_sizes(size: int) -> None:
    for layout in ("maze", "rooms", "warehouse"):
        spec = GeneratorSpec(size=size, agents=(1, 2), obstacles=None, layout=layout)
        sc = draw_layout(spec, world_rng(0, size), 2)
        assert sc.size == size and Distances(sc).feasible


def test_too_many_agents() -> None:
    spec = GeneratorSpec(size=8, agents=(40, 40), obstacles=None, layout="maze")
    with pytest.raises(GenerationError, match="do not fit"):
        generate_one(spec, 0, 0)


def test_random_layout_unchanged_by_component_check() -> None:
    from goalassign.generate import draw

    spec = PRESETS["dense"]
    rng = world_rng(0, 0)
    for _ in range(200):
        sc = draw(spec, rng)
        assert all_connected(sc) == Distances(sc).feasible
