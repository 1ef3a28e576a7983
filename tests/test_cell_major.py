"""``Distances(layout="cell")``: the same distances computed cell-major, and the same episodes from them."""

from __future__ import annotations

import numpy as np
import pytest

from goalassign import StrategySpec, run_strategy
from goalassign.distance import Distances, cell_major_fields, distance_fields
from goalassign.execution import kernel as simkernel
from goalassign.generate import GeneratorSpec, generate
from goalassign.world import Scenario


def _worlds() -> list[Scenario]:
    out = list(generate("paper", 30, seed=3).scenarios)
    out += generate(GeneratorSpec(size=40, agents=(70, 90), obstacles=None, density=0.25, require_reachable=False),
                    4, seed=1).scenarios  # 70-90 goals: several blocks of 32 over two threads; walled-off cells
    out += generate("maze-32", 2, seed=0).scenarios
    return out


def test_cell_major_fields_equal_the_fields_transposed() -> None:
    for sc in _worlds()[-8:]:
        for dtype in (np.int16, np.int32):
            goal = distance_fields(sc.obstacles, sc.goals, dtype)
            cell = cell_major_fields(sc.obstacles, sc.goals, dtype)
            assert cell.dtype == dtype and cell.flags.c_contiguous
            assert np.array_equal(cell, goal.reshape(sc.k, -1).T)
    empty = cell_major_fields(np.zeros((3, 3), dtype=bool), np.zeros((0, 2), dtype=np.int64))
    assert empty.shape == (9, 0)


def test_distances_of_both_layouts_agree() -> None:
    for sc in _worlds():
        a, b = Distances(sc), Distances(sc, layout="cell")
        assert a.cellmajor is None and b.cellmajor is not None
        assert np.array_equal(a.matrix, b.matrix) and a.matrix.dtype == b.matrix.dtype == np.int32
        assert np.array_equal(a.fields, b.fields) and a.fields.dtype == b.fields.dtype
        assert np.shares_memory(b.fields, b.cellmajor)  # a view, not a copy
        assert a.optimal_makespan == b.optimal_makespan
        cell = tuple(sc.agents[0])
        assert a.row(cell).tolist() == b.row(cell).tolist() and a.at(0, cell) == b.at(0, cell)
    c = Distances(sc, layout="cell")
    c.fields = a.fields.copy()  # new fields replace the cell-major copy
    assert c.cellmajor is None and np.array_equal(c.fields, a.fields)


SPECS = [StrategySpec(policy="greedy", ranking="every-step"), StrategySpec(policy="greedy", ranking="once"),
         StrategySpec(policy="optimal", ranking="every-step"), StrategySpec(policy="min-sum", ranking="once"),
         StrategySpec(policy="random"), StrategySpec(policy="greedy", execution="static"),
         StrategySpec(policy="greedy", execution="strict")]


@pytest.mark.parametrize("kernel", [True, False])
def test_episodes_are_the_same_from_either_layout(kernel: bool, monkeypatch: pytest.MonkeyPatch) -> None:
    """The compiled kernels read the cell-major copy for their moves; the Python path reads the view."""
    monkeypatch.setattr(simkernel, "ENABLED", kernel)
    worlds = _worlds() if kernel else _worlds()[:12] + _worlds()[-3:]
    for sc in worlds:
        a, b = Distances(sc), Distances(sc, layout="cell")
        for spec in SPECS:
            ra = run_strategy(sc, spec, seed=4, distances=a).to_json(paths=True)
            rb = run_strategy(sc, spec, seed=4, distances=b).to_json(paths=True)
            assert ra == rb, (spec.display_name, sc.name)


def test_which_strategies_prefer_cell_major() -> None:
    assert simkernel.prefers_cell_major(StrategySpec(policy="greedy"))
    assert simkernel.prefers_cell_major(StrategySpec(policy="optimal", ranking="every-step", execution="reference"))
    assert not simkernel.prefers_cell_major(StrategySpec(policy="optimal", ranking="every-step", execution="static"))
    assert not simkernel.prefers_cell_major(StrategySpec(policy="greedy"), record_steps=True)
    assert not simkernel.prefers_cell_major(StrategySpec(policy="greedy", ranking="once"))
    assert not simkernel.prefers_cell_major(StrategySpec(policy="greedy", view_radius=3))
    assert not simkernel.prefers_cell_major(StrategySpec(policy="random"))
