"""Priority Inheritance with Backtracking (PIBT): one collision-free step for every agent, compiled.

PIBT (Okumura, Machida, Défago and Tamura, *Priority Inheritance with
Backtracking for Iterative Multi-agent Path Finding*, IJCAI 2019 / AIJ 2022)
moves every agent by at most one cell per step, with no two agents on one cell
(vertex conflict) and no two agents trading cells (swap conflict). Agents
decide in decreasing priority; each takes the free candidate cell (its own or a
neighbour) nearest its target; an agent pushed off a cell inherits the pusher's
priority and decides at once, and when it cannot move at all the pusher
backtracks to its next candidate. This is the rule of Okumura's reference
implementation (``pypibt``, the PIBT inside LaCAM), step for step:

* candidates are the agent's cell, then its free neighbours in the order
  up, down, left, right (:data:`goalassign.world.MOVES`), sorted by the BFS
  distance from the agent's target (stable; an optional ``noise`` in ``[0, 1)``
  per agent and candidate is added to the distance to break ties, as
  ``pypibt``'s shuffle does; an unreachable candidate sorts last);
* a candidate is skipped when another agent already reserved it for the next
  step, or when the agent standing on it already moves into this agent's cell
  (a swap);
* an agent that reserves the cell of an agent that has not decided yet makes
  that agent decide first (priority inheritance); if that agent cannot move,
  the reservation is given up and the next candidate tried (backtracking);
* an agent with no candidate left stays.

Everything is arrays (:func:`pibt_step`): cells are flat indices of any graph
given by its neighbour table, so this module knows nothing of scenarios. The
kernel is compiled with numba on first use (cached on disk); the backtracking
uses an explicit stack, so thousands of agents pushing each other in a chain
never overflow the native stack.

Priorities (:func:`elapsed_priorities`) are the steps since an agent last got
or finished a task, with a tie-breaking fraction by agent index, as LoRR's and
``pypibt``'s lifelong PIBT use them.
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np

#: No agent / no cell.
NIL = -1
#: Distance key of an unreachable candidate (fields hold -1 there).
_FAR = 1 << 40


def neighbour_table(blocked: np.ndarray) -> np.ndarray:
    """``(rows * cols, 4)`` int64: the flat index of each cell's free neighbour up, down, left, right, or -1.

    Row 0 is the bottom row, so "up" is row + 1 (:data:`goalassign.world.MOVES`); blocked cells have no
    neighbours and are nobody's neighbour.
    """
    blocked = np.asarray(blocked, dtype=bool)
    rows, cols = blocked.shape
    idx = np.arange(rows * cols, dtype=np.int64).reshape(rows, cols)
    out = np.full((rows, cols, 4), NIL, dtype=np.int64)
    out[:-1, :, 0] = idx[1:, :]
    out[1:, :, 1] = idx[:-1, :]
    out[:, 1:, 2] = idx[:, :-1]
    out[:, :-1, 3] = idx[:, 1:]
    flat = out.reshape(-1, 4)
    free = ~blocked.ravel()
    ok = flat >= 0
    ok[ok] = free[flat[ok]]
    flat[~ok] = NIL
    flat[~free] = NIL
    return flat


def elapsed_priorities(elapsed: np.ndarray) -> np.ndarray:
    """Priorities from the steps since each agent's last task: ``elapsed + (n - i) / (n + 1)``.

    Larger decides first; the fraction makes them distinct, agent 0 first among equals.
    """
    e = np.asarray(elapsed, dtype=np.float64)
    n = e.shape[0]
    return e + (n - np.arange(n)) / (n + 1)


def _step(pos: np.ndarray, nbr: np.ndarray, dist: np.ndarray, target: np.ndarray, order: np.ndarray,
          noise: np.ndarray, occ_now: np.ndarray, occ_next: np.ndarray) -> np.ndarray:  # pragma: no cover
    """One PIBT step (compiled by :func:`_kernel`; see :func:`pibt_step`).

    ``occ_now`` and ``occ_next`` are per-cell scratch arrays holding NIL on entry; they hold NIL again
    on return.
    """
    n = pos.shape[0]
    nxt = np.full(n, -1, dtype=np.int64)
    for i in range(n):
        occ_now[pos[i]] = i
    cand = np.empty((n, 5), dtype=np.int64)
    n_cand = np.zeros(n, dtype=np.int64)
    tried = np.zeros(n, dtype=np.int64)
    stack = np.empty(n, dtype=np.int64)
    keys = np.empty(5, dtype=np.float64)
    for a0 in range(n):
        if nxt[order[a0]] != -1:
            continue
        stack[0] = order[a0]
        depth = 1
        result = -1  # -1: the top frame is new; 0: its pushed agent failed; 1: its pushed agent moved
        while depth > 0:
            i = stack[depth - 1]
            if result == 1:  # the pushed agent found a cell: so did this one (its reservation stands)
                depth -= 1
                continue
            if result == -1:  # a new frame: the candidates, sorted by distance (+ noise), stable
                here = pos[i]
                m = 0
                for d in range(5):
                    v = here if d == 0 else nbr[here, d - 1]
                    if v < 0:
                        continue
                    key = 0.0
                    if target[i] >= 0:
                        dv = dist[target[i], v]
                        key = float(dv) if dv >= 0 else float(_FAR)
                    key += noise[i, d]
                    j = m
                    while j > 0 and keys[j - 1] > key:
                        keys[j] = keys[j - 1]
                        cand[i, j] = cand[i, j - 1]
                        j -= 1
                    keys[j] = key
                    cand[i, j] = v
                    m += 1
                n_cand[i] = m
                tried[i] = 0
            outcome = 0  # 0: no candidate left; 1: reserved a cell; 2: reserved and pushed its holder
            while tried[i] < n_cand[i]:
                v = cand[i, tried[i]]
                tried[i] += 1
                if occ_next[v] != -1:
                    continue  # reserved already
                j = occ_now[v]
                if j != -1 and nxt[j] == pos[i]:
                    continue  # j moves into this agent's cell: a swap
                nxt[i] = v
                occ_next[v] = i
                if j != -1 and nxt[j] == -1:
                    stack[depth] = j  # priority inheritance: j decides now
                    depth += 1
                    outcome = 2
                else:
                    outcome = 1
                break
            if outcome == 2:
                result = -1
            elif outcome == 1:
                depth -= 1
                result = 1
            else:  # stay, and tell the pusher (if any) that this agent cannot move
                nxt[i] = pos[i]
                occ_next[pos[i]] = i
                depth -= 1
                result = 0
    for i in range(n):
        occ_now[pos[i]] = -1
        occ_next[nxt[i]] = -1
    return nxt


@functools.cache
def _kernel() -> Any:
    """:func:`_step` compiled by numba (or loaded from its on-disk cache), on first use."""
    import numba

    return numba.njit(cache=True, nogil=True)(_step)


class Pibt:
    """PIBT on one graph: holds the neighbour table and the per-cell scratch between steps.

    ``nbr`` is a :func:`neighbour_table` (or any ``(cells, 4)`` int64 table, -1 for none).
    """

    def __init__(self, nbr: np.ndarray) -> None:
        self.nbr = np.ascontiguousarray(nbr, dtype=np.int64)
        cells = self.nbr.shape[0]
        self._occ_now = np.full(cells, NIL, dtype=np.int64)
        self._occ_next = np.full(cells, NIL, dtype=np.int64)

    def step(self, pos: np.ndarray, dist: np.ndarray, target: np.ndarray, priority: np.ndarray,
             noise: np.ndarray | None = None) -> np.ndarray:
        """Next cells (flat, ``(n,)`` int64) of agents at ``pos``: see :func:`pibt_step`."""
        pos = np.ascontiguousarray(pos, dtype=np.int64)
        n = pos.shape[0]
        order = np.argsort(-np.asarray(priority, dtype=np.float64), kind="stable").astype(np.int64)
        tie = np.zeros((n, 5)) if noise is None else np.ascontiguousarray(noise, dtype=np.float64)
        if tie.shape != (n, 5) or (tie < 0).any() or (tie >= 1).any():
            raise ValueError("noise must be an (n, 5) array of values in [0, 1)")
        tgt = np.ascontiguousarray(target, dtype=np.int64)
        return np.asarray(_kernel()(pos, self.nbr, dist, tgt, order, tie, self._occ_now, self._occ_next))


def pibt_step(pos: np.ndarray, nbr: np.ndarray, dist: np.ndarray, target: np.ndarray, priority: np.ndarray,
              noise: np.ndarray | None = None) -> np.ndarray:
    """One PIBT step for every agent: the next flat cell of each (module docstring for the rule).

    ``pos``: ``(n,)`` distinct flat cells; ``nbr``: the graph's :func:`neighbour_table`;
    ``dist``: ``(T, cells)`` BFS distances (-1 unreachable) of T targets, any integer type;
    ``target``: ``(n,)`` row of ``dist`` each agent heads for (-1: none, it prefers to stay);
    ``priority``: ``(n,)``, larger decides first (ties: lower index first); ``noise``: optional
    ``(n, 5)`` tie-breaks in ``[0, 1)`` per candidate slot (own cell, up, down, left, right).
    """
    return Pibt(nbr).step(pos, dist, target, priority, noise)
