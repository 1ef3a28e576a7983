"""Turning rankings into targets: index-priority resolution (serial dictatorship).

Agent 1 takes its first choice; each later agent takes its highest-ranked
goal not already taken. An agent whose ranking runs out gets no target (-1).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def serial_dictatorship(
    rankings: Sequence[Sequence[int]], order: Sequence[int] | None = None
) -> list[int]:
    """Resolve ``rankings[i]`` (goal ids, best first) into one target per ranking.

    ``order`` is the priority order over ranking positions (default 0, 1, 2...,
    i.e. agent index order). Returns the goal each one gets, or -1.
    """
    n = len(rankings)
    prio = range(n) if order is None else order
    taken: set[int] = set()
    out = [-1] * n
    for i in prio:
        for g in rankings[i]:
            g = int(g)
            if g not in taken:
                taken.add(g)
                out[i] = g
                break
    return out


def resolve(rankings: dict[int, Sequence[int]]) -> dict[int, int]:
    """Resolve a mapping agent index -> ranking, lower agent index first."""
    agents = sorted(rankings)
    targets = serial_dictatorship([rankings[a] for a in agents])
    return dict(zip(agents, targets, strict=True))


def targets_array(k: int, resolved: dict[int, int]) -> np.ndarray:
    """Dense target array of length k (-1 where none)."""
    out = np.full(k, -1, dtype=np.int64)
    for a, g in resolved.items():
        out[a] = g
    return out
