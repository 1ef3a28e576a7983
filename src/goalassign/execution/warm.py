"""Compile every numba kernel of the package once: :func:`warm_cache` (``scripts/install.sh`` calls it)."""

from __future__ import annotations

__all__ = ["warm_cache"]


def warm_cache() -> None:
    """Compile (or load) every numba kernel of the package once, for each field dtype.

    Runs a few tiny worlds through BFS, the solvers and both simulation paths;
    ``scripts/install.sh`` calls it so that no user call pays for compilation.
    numba is imported first: small matrices and grids take the numpy / plain-Python
    paths only while it is not loaded, and these worlds are small.
    """
    import numba  # noqa: F401

    from ..distance import Distances, bottleneck_lower_bound, distance_fields, goal_rows
    from ..spec import StrategySpec
    from ..world import Scenario
    from .run import run_strategy

    for size in (4, 12, 200):  # int8, int16 and int32 fields (free cells - 1 > 32767 at 200x200)
        sc = Scenario.from_cells(size, [[0, 0], [0, 1], [1, 0]], [[size - 1, size - 1], [size - 1, 0], [0, size - 1]])
        dist = Distances(sc)
        cells = Distances(sc, layout="cell")
        distance_fields(sc.obstacles, sc.goals)
        goal_rows(sc.obstacles, sc.goals, sc.agents, limit=size)
        bottleneck_lower_bound(sc.obstacles, sc.goals, sc.agents)
        for policy, rank in (("greedy", "every-step"), ("greedy", "once"), ("optimal", "every-step"),
                             ("min-sum", "once")):
            for d in (dist, cells):
                run_strategy(sc, StrategySpec(policy=policy, ranking=rank, execution="reference"), distances=d)
