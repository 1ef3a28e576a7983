"""PIBT: the compiled step against a plain reimplementation (200 worlds) and pymapf's; no conflict on any step."""

from __future__ import annotations

import random
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from goalassign.distance import distance_fields
from goalassign.fieldcache import FieldCache
from goalassign.lorr import load_lorr
from goalassign.pibt import NIL, Pibt, elapsed_priorities, neighbour_table, pibt_step
from goalassign.tasks import task_set

Cell = tuple[int, int]
ROOM = Path(__file__).parent / "data" / "lorr" / "room.domain" / "room-example_150.json"


class PlainPibt:
    """PIBT as Okumura's pypibt writes it (recursive, dicts), with this project's candidate order and keys."""

    def __init__(self, nbr: np.ndarray, dist: np.ndarray, target: np.ndarray, noise: np.ndarray) -> None:
        self.nbr, self.dist, self.target, self.noise = nbr, dist, target, noise
        self.failures = 0

    def key(self, i: int, slot: int, v: int) -> float:
        if self.target[i] < 0:
            return float(self.noise[i, slot])
        d = int(self.dist[self.target[i], v])
        return (float(d) if d >= 0 else float(1 << 40)) + float(self.noise[i, slot])

    def candidates(self, i: int, here: int) -> list[int]:
        slots = [(0, here)] + [(s + 1, int(v)) for s, v in enumerate(self.nbr[here]) if v >= 0]
        return [v for _, v in sorted(slots, key=lambda sv: self.key(i, sv[0], sv[1]))]  # sorted() is stable

    def funnel(self, i: int, q_from: list[int], q_to: list[int], now: dict[int, int], nxt: dict[int, int]) -> bool:
        for v in self.candidates(i, q_from[i]):
            if v in nxt:
                continue
            j = now.get(v)
            if j is not None and q_to[j] == q_from[i]:
                continue
            q_to[i] = v
            nxt[v] = i
            if j is not None and q_to[j] == NIL and not self.funnel(j, q_from, q_to, now, nxt):
                continue
            return True
        self.failures += 1
        q_to[i] = q_from[i]
        nxt[q_from[i]] = i
        return False

    def step(self, pos: np.ndarray, priority: np.ndarray) -> np.ndarray:
        q_from = [int(p) for p in pos]
        q_to = [NIL] * len(q_from)
        now = {p: i for i, p in enumerate(q_from)}
        nxt: dict[int, int] = {}
        for i in sorted(range(len(q_from)), key=lambda a: -priority[a]):
            if q_to[i] == NIL:
                self.funnel(i, q_from, q_to, now, nxt)
        return np.asarray(q_to, dtype=np.int64)


def pymapf_keys(plain: PlainPibt, cols: int, here: dict[str, tuple[int, int]]) -> Callable[[str, Cell], float]:
    """pymapf's distance callable giving this project's sort keys (distance + the candidate slot's noise)."""

    def key(name: str, cell: Cell) -> float:
        i, v, p = int(name), cell[0] * cols + cell[1], here[name][0] * cols + here[name][1]
        slot = 0 if v == p else 1 + plain.nbr[p].tolist().index(v)
        return plain.key(i, slot, v)

    return key


def assert_valid_step(pos: np.ndarray, nxt: np.ndarray, nbr: np.ndarray) -> None:
    """No vertex conflict, no swap, and every move to a neighbour or a stay."""
    assert len(set(nxt.tolist())) == len(nxt), "vertex conflict"
    at = {int(p): i for i, p in enumerate(pos)}
    for i, (a, b) in enumerate(zip(pos.tolist(), nxt.tolist(), strict=True)):
        assert b == a or b in nbr[a].tolist(), f"agent {i} jumps from {a} to {b}"
        j = at.get(b)
        assert j is None or j == i or nxt[j] != a, f"agents {i} and {j} swap"


def small_world(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A random grid, agents on distinct free cells, targets, and the targets' fields (flat)."""
    rows, cols = int(rng.integers(3, 9)), int(rng.integers(3, 9))
    blocked = rng.random((rows, cols)) < rng.uniform(0.0, 0.35)
    free = np.flatnonzero(~blocked.ravel())
    if free.size < 2:
        blocked[:] = False
        free = np.arange(rows * cols)
    n = int(rng.integers(1, max(2, int(free.size * 0.8))))
    pos = rng.choice(free, size=n, replace=False).astype(np.int64)
    n_targets = int(rng.integers(1, n + 1))
    tcells = rng.choice(free, size=n_targets, replace=True)
    dist = distance_fields(blocked, np.stack(np.divmod(tcells, cols), axis=1)).reshape(n_targets, -1)
    target = rng.integers(-1, n_targets, size=n).astype(np.int64)
    return blocked, neighbour_table(blocked), pos, dist, target


def test_neighbour_table() -> None:
    blocked = np.array([[False, False, True], [False, False, False]])  # row 0 is the bottom row
    nbr = neighbour_table(blocked)
    assert nbr[0].tolist() == [3, NIL, NIL, 1]  # up to (1, 0), nothing down or left, right to (0, 1)
    assert nbr[1].tolist() == [4, NIL, 0, NIL]  # right of (0, 1) is blocked
    assert nbr[2].tolist() == [NIL] * 4  # a blocked cell has no neighbours
    assert nbr[5].tolist() == [NIL, NIL, 4, NIL]  # (1, 2): down is the blocked (0, 2)


@pytest.mark.parametrize("with_noise", [False, True])
def test_step_equals_the_plain_reimplementation_on_200_worlds(with_noise: bool) -> None:
    rng = np.random.default_rng(20 + with_noise)
    failures = 0
    for _ in range(200):
        _, nbr, pos, dist, target = small_world(rng)
        n = len(pos)
        noise = rng.random((n, 5)) if with_noise else np.zeros((n, 5))
        priority = rng.permutation(n).astype(float) if rng.random() < 0.5 else elapsed_priorities(
            rng.integers(0, 3, size=n))
        plain = PlainPibt(nbr, dist, target, noise)
        pibt = Pibt(nbr)  # one object for all steps: its per-cell scratch must be clean after each
        for step in range(5):  # a few steps from the same world, each from the last one's cells
            expected = plain.step(pos, priority)
            got = pibt.step(pos, dist, target, priority, noise) if step else pibt_step(pos, nbr, dist, target,
                                                                                      priority, noise)
            assert got.tolist() == expected.tolist()
            assert_valid_step(pos, got, nbr)
            assert (pibt._occ_now == NIL).all() and (pibt._occ_next == NIL).all()
            pos = got
        failures += plain.failures
    assert failures > 50  # backtracking (a pushed agent that cannot move) is exercised, not only free moves


def test_step_equals_pymapf_where_no_inheritance_fails() -> None:
    """pymapf's pibt_step, fed this project's keys (so no tie is left to its shuffle), gives the same step.

    Where a pushed agent cannot move, pymapf undoes the whole chain (its journal) and lets that agent decide
    again later, while Okumura's rule (ours) keeps it in place: there the two may differ, and both are valid.
    """
    import pymapf
    from pymapf.algorithms.pibt import pibt_step as pymapf_step

    rng = np.random.default_rng(7)
    same = compared = 0
    for _ in range(150):
        blocked, nbr, pos, dist, target = small_world(rng)
        n, cols = len(pos), blocked.shape[1]
        target = np.where(target < 0, 0, target)  # pymapf wants a goal for everyone
        noise = rng.random((n, 5)) * 0.9 + 0.05
        priority = elapsed_priorities(rng.integers(0, 4, size=n))
        plain = PlainPibt(nbr, dist, target, noise)
        ours = pibt_step(pos, nbr, dist, target, priority, noise)
        expected = plain.step(pos, priority)
        assert ours.tolist() == expected.tolist()
        names = [str(i) for i in range(n)]
        here = {names[i]: divmod(int(pos[i]), cols) for i in range(n)}

        theirs = pymapf_step(pymapf.GridMap(blocked.astype(int).tolist()), names, here,
                             {names[i]: here[names[i]] for i in range(n)}, {names[i]: priority[i] for i in range(n)},
                             pymapf_keys(plain, cols, here), rng=random.Random(0))
        if theirs is not None:
            flat = np.asarray([theirs[nm][0] * cols + theirs[nm][1] for nm in names], dtype=np.int64)
            assert_valid_step(pos, flat, nbr)
        if plain.failures == 0:
            compared += 1
            assert theirs is not None
            same += int(flat.tolist() == ours.tolist())
    assert compared > 50 and same == compared


def test_no_conflict_on_any_step_of_lifelong_episodes() -> None:
    """150 robots of the room problem for 300 steps: each takes the next task's errands in turn."""
    sc = load_lorr(ROOM)
    tasks = task_set(sc)
    assert tasks is not None
    cache = FieldCache(sc.obstacles, limit_bytes=64 * 2**20)
    nbr = neighbour_table(cache.box)
    pos = cache.local(sc.agents)
    pibt = Pibt(nbr)
    rng = np.random.default_rng(0)
    next_task, errand = sc.k, np.zeros(sc.k, dtype=np.int64)
    task_of = np.arange(sc.k)
    elapsed = np.zeros(sc.k)
    done = 0
    for _ in range(300):
        goals = np.stack([tasks.task(t)[e] for t, e in zip(task_of.tolist(), errand.tolist(), strict=True)])
        uniq, inv = np.unique(goals, axis=0, return_inverse=True)
        dist = np.stack([f.ravel() for f in cache.fields(uniq)])
        nxt = pibt.step(pos, dist, inv.ravel(), elapsed_priorities(elapsed), rng.random((sc.k, 5)))
        assert_valid_step(pos, nxt, nbr)
        pos = nxt
        elapsed += 1
        arrived = np.flatnonzero(pos == cache.local(goals))
        for i in arrived.tolist():
            errand[i] += 1
            if errand[i] == len(tasks.task(task_of[i])):
                done += 1
                task_of[i], errand[i], elapsed[i] = next_task % tasks.count, 0, 0
                next_task += 1
    assert done > 100  # the robots do finish tasks
    assert cache.bytes <= cache.limit_bytes


def test_bad_noise() -> None:
    nbr = neighbour_table(np.zeros((2, 2), dtype=bool))
    with pytest.raises(ValueError, match="noise"):
        pibt_step(np.array([0]), nbr, np.zeros((1, 4), dtype=np.int32), np.array([0]), np.array([1.0]),
                  np.ones((1, 5)))
