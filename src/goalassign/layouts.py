"""Structured generator layouts: mazes, rooms and warehouses.

:func:`draw_layout` is what :func:`goalassign.generate.draw` calls for a
:class:`~goalassign.generate.GeneratorSpec` whose ``layout`` is not
``"random"``. The obstacle structure comes from the layout and ``size``; the
spec's ``obstacles`` and ``density`` fields are ignored. Agents and goals are
drawn uniformly without overlap (agents first, then goals) from the free cells
of the largest 4-connected component, so every goal is reachable from every
agent. All randomness comes from the numpy ``Generator`` passed in, so a
``(seed, index)`` pair gives the same world everywhere.

``maze``
    A perfect maze by randomized depth-first search: passage cells at odd
    ``(row, col)``, walls between them carved along a random spanning tree
    (corridors one cell wide, exactly one route between two cells). On an even
    side the last row and column stay walls.
``rooms``
    Square rooms of side ``max(3, size // 5)`` separated by one-cell walls;
    every pair of neighbouring rooms along a random spanning tree gets a
    one-cell door at a random place of their wall, and each other neighbouring
    pair gets one with probability 1/2 (so there are cycles).
``warehouse``
    Shelf blocks two cells deep and ``max(2, size // 8)`` long, in columns
    separated by one-cell aisles and rows separated by one-cell cross aisles,
    inside a free border of ``max(2, size // 16)`` cells (where agents and
    goals are most often drawn in real warehouses is not modelled: all free
    cells are equally likely).

:func:`largest_component` is also what the ``component`` placement of random
layouts uses (:mod:`goalassign.generate`). This module does not import
:mod:`goalassign.generate` (it owns :class:`GenerationError`, which that module
re-exports), so the two form no import cycle.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from .world import Scenario

if TYPE_CHECKING:
    from .generate import GeneratorSpec

_FOUR = np.array([[0, 1, 0], [1, 1, 1], [0, 1, 0]], dtype=bool)


class GenerationError(RuntimeError):
    """No acceptable world: none after ``max_attempts`` draws, or the agents and goals do not fit."""


def maze_obstacles(size: int, rng: np.random.Generator) -> np.ndarray:
    """Obstacle mask ``[row, col]`` of a randomized-DFS perfect maze."""
    blocked = np.ones((size, size), dtype=bool)
    cells = (size - 1) // 2  # passage cells per side at odd coordinates 1, 3, ..
    if cells < 1:
        blocked[:] = False
        return blocked
    visited = np.zeros((cells, cells), dtype=bool)
    start = (int(rng.integers(cells)), int(rng.integers(cells)))
    visited[start] = True
    blocked[2 * start[0] + 1, 2 * start[1] + 1] = False
    stack = [start]
    steps = ((1, 0), (-1, 0), (0, -1), (0, 1))
    while stack:
        r, c = stack[-1]
        options = [(r + dr, c + dc) for dr, dc in steps
                   if 0 <= r + dr < cells and 0 <= c + dc < cells and not visited[r + dr, c + dc]]
        if not options:
            stack.pop()
            continue
        nr, nc = options[int(rng.integers(len(options)))]
        visited[nr, nc] = True
        blocked[2 * nr + 1, 2 * nc + 1] = False
        blocked[r + nr + 1, c + nc + 1] = False  # the wall cell between the two passages
        stack.append((nr, nc))
    return blocked


def rooms_obstacles(size: int, rng: np.random.Generator, room: int | None = None) -> np.ndarray:
    """Obstacle mask of a grid of rooms with doors (connected)."""
    room = room or max(3, size // 5)
    pitch = room + 1
    blocked = np.zeros((size, size), dtype=bool)
    lines = list(range(room, size - 1, pitch))  # wall rows/cols (never the last row/col)
    for w in lines:
        blocked[w, :] = True
        blocked[:, w] = True
    n_rooms = len(lines) + 1
    if n_rooms < 2:
        return blocked

    def span(i: int) -> tuple[int, int]:
        lo = i * pitch
        return lo, min(size, lo + room)

    # Neighbouring room pairs: (i, j) -> (i+1, j) through a wall row, (i, j) -> (i, j+1) through a wall col.
    edges: list[tuple[tuple[int, int], tuple[int, int]]] = []
    for i in range(n_rooms):
        for j in range(n_rooms):
            if i + 1 < n_rooms:
                edges.append(((i, j), (i + 1, j)))
            if j + 1 < n_rooms:
                edges.append(((i, j), (i, j + 1)))
    order = rng.permutation(len(edges))
    parent = {(i, j): (i, j) for i in range(n_rooms) for j in range(n_rooms)}

    def find(x: tuple[int, int]) -> tuple[int, int]:
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    for e in order.tolist():
        a, b = edges[e]
        ra, rb = find(a), find(b)
        in_tree = ra != rb
        if in_tree:
            parent[ra] = rb
        extra = bool(rng.random() < 0.5)
        if not (in_tree or extra):
            continue
        if a[0] != b[0]:  # vertical neighbours: door in wall row between them
            lo, hi = span(a[1])
            blocked[lines[a[0]], int(rng.integers(lo, hi))] = False
        else:
            lo, hi = span(a[0])
            blocked[int(rng.integers(lo, hi)), lines[a[1]]] = False
    return blocked


def warehouse_obstacles(size: int, rng: np.random.Generator) -> np.ndarray:
    """Obstacle mask of shelf blocks with aisles inside a free border (deterministic layout).

    ``rng`` is accepted for a uniform signature; the shelves themselves are
    regular, as in real warehouses (only agents and goals are random).
    """
    del rng
    blocked = np.zeros((size, size), dtype=bool)
    border = max(2, size // 16)
    length = max(2, size // 8)
    depth = 2
    r = border
    while r + depth <= size - border:
        c = border
        while c + length <= size - border:
            blocked[r : r + depth, c : c + length] = True
            c += length + 1
        r += depth + 1
    return blocked


_LAYOUTS = {"maze": maze_obstacles, "rooms": rooms_obstacles, "warehouse": warehouse_obstacles}


def largest_component(blocked: np.ndarray) -> np.ndarray:
    """Mask of the largest 4-connected component of free cells (ties: the first in label order)."""
    # scipy here, not at the top: `goalassign generate --help` loads this module and must start light.
    from scipy import ndimage

    labels, count = ndimage.label(~blocked, structure=_FOUR)
    if count == 0:
        return np.zeros_like(blocked)
    sizes = np.bincount(labels.ravel())[1:]
    return labels == (int(np.argmax(sizes)) + 1)


def draw_layout(spec: GeneratorSpec, rng: np.random.Generator, k: int) -> Scenario:
    """One world of a structured layout with ``k`` agents and goals (see the module docstring)."""
    try:
        make = _LAYOUTS[spec.layout]
    except KeyError:
        raise ValueError(f"unknown layout {spec.layout!r}; choose from random, {', '.join(_LAYOUTS)}") from None
    n = spec.size
    blocked = make(n, rng)
    comp = largest_component(blocked)
    free = np.flatnonzero(comp.ravel())
    if 2 * k > free.size:
        raise GenerationError(
            f"{k} agents and {k} goals do not fit in the {free.size} connected free cells "
            f"of a {n}x{n} {spec.layout}"
        )
    cells = free[rng.choice(free.size, size=2 * k, replace=False)]
    rc = np.stack(np.divmod(cells, n), axis=1).astype(np.int64)
    # Cells outside the main component are walled off too, so no cell is free but unreachable.
    # Distinct free cells by construction: no from_cells validation (its per-cell loop over the
    # obstacles took three quarters of the draw).
    return Scenario(n, rc[:k], rc[k:], ~comp, meta={"layout": spec.layout})
