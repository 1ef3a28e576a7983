"""The ``reference`` step simulation of the classical policies, compiled.

Same rules as :mod:`goalassign.execution.rules` (``step_reference``, ``finish``) and
:mod:`goalassign.execution.loop` (the step loop), over arrays instead of Python objects, with no
Python per agent per step:

* every step, active agents (index order) move to the free neighbour not
  occupied at the start of the step that is nearest their target (ties up,
  down, left, right; an unreachable neighbour counts as farther than any
  real distance), even if farther; a cell already proposed by a
  lower-numbered agent makes the agent stay and counts one collision;
* then an agent standing on an unclaimed goal finishes and claims it;
* rank ``once`` with ``lost_target="stand"``: an agent whose target was
  claimed has no target any more and stands still;
* ``every-step`` ranking, re-done at every step after t=0: greedy (the
  nearest untaken remaining goal, ties by letter, unreachable last; this is
  serial dictatorship over distance-order rankings) entirely in the kernel;
  optimal and min-sum solve the active-agents x remaining-goals matrix with
  their solver (one call per step, as :class:`~goalassign.policies.classical.SolverPolicy`
  does), and the kernel resolves "own goal first, then by distance" rankings
  by serial dictatorship.

The t=0 targets come before :func:`run_reference`: from :func:`first_targets`
for greedy, optimal and min-sum (their rankings, resolved in the kernel, under
any execution), from the policy itself otherwise; so rank-once strategies of
every classical policy, random included, run here. Cells are flat indices
``row * N + col``. :func:`covers` says which strategies this module runs;
everything else (and any run that records its steps) stays on the Python path.

numba is imported on first use only; the kernels are cached on disk
(``cache=True``) and :func:`goalassign.execution.warm.warm_cache` compiles every variant once (the
install script calls it).
"""

from __future__ import annotations

import functools
import os
import threading
import weakref
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from ..distance import Distances
    from ..policies.base import Policy
    from .episode import Episode

#: Whether the kernels run at all (False: every strategy takes the Python path; for comparisons).
#: The environment variable ``GOALASSIGN_SIMKERNEL=0`` turns them off in a new process.
ENABLED: bool = os.environ.get("GOALASSIGN_SIMKERNEL", "1") != "0"
#: Policies whose ``every-step`` ranking the kernels compute (optimal/min-sum under full information).
EVERY_STEP_POLICIES: tuple[str, ...] = ("greedy", "optimal", "min-sum")
#: Policies whose ``once`` episodes the kernels step (ranked at t=0 by the policy itself).
ONCE_POLICIES: tuple[str, ...] = ("greedy", "random", "optimal", "min-sum")

#: Ranks an unreachable goal after every reachable one (greedy's ranking; moves never take such a cell).
_FAR = 1 << 62


def _classical_class(name: str) -> type | None:
    from ..policies import classical

    return {
        "greedy": classical.Greedy,
        "random": classical.RandomPolicy,
        "optimal": classical.OptimalPolicy,
        "min-sum": classical.MinSumPolicy,
    }.get(name)


def covers(policy: Policy, execution: str, ranking: str, protocol: str, record_steps: bool) -> bool:
    """Whether :func:`run_reference` runs this strategy (same results as the Python path).

    Only the classical policies' own classes (not subclasses, which may rank
    differently), the ``reference`` execution, the one-round protocol, and no
    step records.
    """
    if not ENABLED or execution != "reference" or protocol != "one-round" or record_steps:
        return False
    cls = _classical_class(policy.name)
    if cls is None or type(policy) is not cls:
        return False
    if ranking == "once":
        return policy.name in ONCE_POLICIES
    if ranking != "every-step" or policy.name not in EVERY_STEP_POLICIES:
        return False
    # Optimal/min-sum read the team matrix, which restricted information forbids (the Python path raises).
    return policy.name == "greedy" or policy.information == "full"


# --- kernels (plain Python here; compiled by _kernels) -----------------------------------------


def _neighbours(free: np.ndarray) -> np.ndarray:  # pragma: no cover - compiled
    """``(N*N, 4)`` flat neighbour cells in MOVES order (up, down, left, right), -1 where blocked."""
    n = free.shape[0]
    out = np.full((n * n, 4), -1, dtype=np.int32)
    for r in range(n):
        for c in range(n):
            p = r * n + c
            if r + 1 < n and free[r + 1, c]:
                out[p, 0] = p + n
            if r > 0 and free[r - 1, c]:
                out[p, 1] = p - n
            if c > 0 and free[r, c - 1]:
                out[p, 2] = p - 1
            if c + 1 < n and free[r, c + 1]:
                out[p, 3] = p + 1
    return out


def _transpose(fields: np.ndarray, out: np.ndarray, lo: int, hi: int) -> None:  # pragma: no cover - compiled
    """``out[cell, goal] = fields[goal, cell]`` for lo <= cell < hi, in 64 x 64 tiles (the cell-major copy)."""
    n_goals = fields.shape[0]
    for c0 in range(lo, hi, 64):
        c1 = min(hi, c0 + 64)
        for g0 in range(0, n_goals, 64):
            g1 = min(n_goals, g0 + 64)
            for g in range(g0, g1):
                for c in range(c0, c1):
                    out[c, g] = fields[g, c]


def _resolve(cellmajor: np.ndarray, pos: np.ndarray, act: np.ndarray, n_act: int, remaining: np.ndarray,
             own: np.ndarray, targets: np.ndarray, taken: np.ndarray, stamp: int) -> None:  # pragma: no cover
    """Serial dictatorship over "own goal first (if any), then by distance" rankings.

    Agent ``act[j]`` takes ``own[j]`` if that is not taken yet, else the untaken
    remaining goal nearest it (ties by goal index, unreachable last), else none
    (-1). With ``own`` all -1 this is greedy's ranking and resolution.
    ``cellmajor[cell]`` holds the distances from ``cell`` to every goal (one
    contiguous row per agent: the fields ``(goals, cells)`` would cost a cache
    miss per goal).
    """
    n_goals = remaining.shape[0]
    for j in range(n_act):
        i = act[j]
        g = own[j]
        if g >= 0 and taken[g] != stamp:
            targets[i] = g
            taken[g] = stamp
            continue
        p = pos[i]
        best = -1
        best_d = 0
        for x in range(n_goals):
            if not remaining[x] or taken[x] == stamp:
                continue
            d = int(cellmajor[p, x])
            if d < 0:
                d = _FAR
            if best < 0 or d < best_d:
                best = x
                best_d = d
        targets[i] = best
        if best >= 0:
            taken[best] = stamp


def _advance(nbr: np.ndarray, fields: np.ndarray, cellmajor: np.ndarray, goal_at: np.ndarray, pos: np.ndarray,
             act: np.ndarray, n_act: int, remaining: np.ndarray, targets: np.ndarray, arrivals: np.ndarray,
             finished_on: np.ndarray, t: int, t_stop: int, greedy: bool, stand: bool, cm_moves: bool,
             occ: np.ndarray, prop: np.ndarray, taken: np.ndarray, own: np.ndarray, hist: np.ndarray,
             counts: np.ndarray) -> tuple[int, int]:  # pragma: no cover - compiled
    """Run steps from ``t`` until ``t_stop`` or until no agent is active; returns ``(t, n_act)``.

    Moves read ``fields[goal, cell]``, or ``cellmajor[cell, goal]`` (the same number) with
    ``cm_moves`` (a :class:`~goalassign.distance.Distances` computed cell-major has no fields).

    ``act[:n_act]`` lists the active agents in index order (kept compact);
    ``hist[s]`` gets every agent's cell after step ``t + s + 1``;
    ``counts`` accumulates [collisions, rankings answered].
    """
    t0 = t
    while n_act > 0 and t < t_stop:
        stamp = t + 1  # unique per step: marks of earlier steps never match
        if greedy and t > 0:
            _resolve(cellmajor, pos, act, n_act, remaining, own, targets, taken, stamp)
            counts[1] += n_act
        for j in range(n_act):
            occ[pos[act[j]]] = stamp  # cells occupied at the start of the step
        for j in range(n_act):  # index order: on a same-cell proposal the lower-numbered agent moves
            i = act[j]
            g = targets[i]
            best = -1
            best_d = 0
            if g >= 0:
                p = pos[i]
                for m in range(4):
                    q = nbr[p, m]
                    if q < 0 or occ[q] == stamp:
                        continue
                    d = int(cellmajor[q, g]) if cm_moves else int(fields[g, q])
                    if d < 0:  # the target cannot be reached from there: never taken
                        continue
                    if best < 0 or d < best_d:
                        best = q
                        best_d = d
            if best >= 0 and prop[best] == stamp:
                counts[0] += 1
                best = -1
            if best >= 0:
                prop[best] = stamp
                pos[i] = best
        t += 1
        hist[t - t0 - 1, :] = pos
        kept = 0
        for j in range(n_act):  # an agent on an unclaimed goal finishes and claims it
            i = act[j]
            g = goal_at[pos[i]]
            if g >= 0 and remaining[g]:
                remaining[g] = False
                arrivals[i] = t
                finished_on[i] = g
            else:
                act[kept] = i
                kept += 1
        n_act = kept
        if stand:  # rank once: a target another agent claimed is lost
            for j in range(n_act):
                i = act[j]
                if targets[i] >= 0 and not remaining[targets[i]]:
                    targets[i] = -1
    return t, n_act


def _run(nbr: np.ndarray, fields: np.ndarray, cellmajor: np.ndarray, goal_at: np.ndarray, start: np.ndarray,
         targets: np.ndarray, max_steps: int, greedy: bool, stand: bool,
         cm_moves: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray, int, int, int, int]:  # pragma: no cover
    """A whole episode (fixed targets, or greedy re-ranking) in one call: one dispatch, not one per step.

    Returns ``(history, arrivals, finished_on, t, agents left, collisions, rankings)``;
    ``history[s]`` is every agent's cell after step ``s`` (row 0: the start), in a
    buffer doubled as needed (memory grows with the steps actually run).
    """
    k = start.shape[0]
    n_cells = nbr.shape[0]
    n_goals = cellmajor.shape[1] if cm_moves else fields.shape[0]
    pos = start.copy()
    act = np.arange(k)
    remaining = np.ones(n_goals, dtype=np.bool_)
    arrivals = np.full(k, -1, dtype=np.int64)
    finished_on = np.full(k, -1, dtype=np.int64)
    occ = np.zeros(n_cells, dtype=np.int64)
    prop = np.zeros(n_cells, dtype=np.int64)
    taken = np.zeros(n_goals, dtype=np.int64)
    own = np.full(k, -1, dtype=np.int64)
    counts = np.zeros(2, dtype=np.int64)
    chunk = max(1, min(max_steps, 64))
    hist = np.empty((chunk, k), dtype=np.int64)
    history = np.empty((chunk + 1, k), dtype=np.int32)
    history[0] = start
    t = 0
    n_act = k
    while n_act > 0 and t < max_steps:
        t1, n_act = _advance(nbr, fields, cellmajor, goal_at, pos, act, n_act, remaining, targets, arrivals,
                             finished_on, t, min(max_steps, t + chunk), greedy, stand, cm_moves, occ, prop, taken,
                             own, hist, counts)
        if t1 + 1 > history.shape[0]:
            grown = np.empty((max(2 * history.shape[0], t1 + 1), k), dtype=np.int32)
            grown[: t + 1] = history[: t + 1]
            history = grown
        history[t + 1: t1 + 1] = hist[: t1 - t]
        t = t1
    return history[: t + 1], arrivals, finished_on, t, n_act, counts[0], counts[1]


_KERNELS_LOCK = threading.Lock()


@functools.cache
def _kernels() -> Any:
    """The kernels compiled by numba (or loaded from its on-disk cache), on first use.

    A kernel that calls another finds it as a module global at compile time, so each
    compiled callee replaces its plain-Python original in this module first (once,
    under a lock: episodes may start on several threads).
    """
    import numba

    with _KERNELS_LOCK:
        jit = numba.njit(cache=True, nogil=True)
        glob = globals()
        for name in ("_resolve", "_advance"):
            if not isinstance(glob[name], numba.core.registry.CPUDispatcher):
                glob[name] = jit(glob[name])
        return jit(_neighbours), jit(_transpose), glob["_resolve"], glob["_advance"], jit(_run)


# --- the driver ---------------------------------------------------------------------------------


@dataclass
class KernelRun:
    """What :func:`run_reference` hands back to ``run_episode``."""

    t: int
    failed: bool
    collisions: int
    #: Rankings answered after t=0 (every-step re-ranking), for the episode's status counts.
    ranked: int
    arrivals: list[int | None]
    finished_on: list[int | None]
    paths: list[list[tuple[int, int]]]


def prefers_cell_major(spec: Any, record_steps: bool = False) -> bool:
    """Whether a :class:`~goalassign.spec.StrategySpec` runs here ranking every step on every cell's
    distances, so that its :class:`~goalassign.distance.Distances` is best computed cell-major
    (``layout="cell"``: no goal-major fields, no transposed copy). Only a matter of speed: any
    other reader of those distances gets the same fields, made on first use."""
    return (ENABLED and spec.policy in EVERY_STEP_POLICIES and spec.resolved_ranking() == "every-step"
            and spec.resolved_execution() == "reference" and spec.protocol == "one-round" and not record_steps
            and spec.view_radius is None and spec.navigation in (None, "bfs") and spec.stream_goals is None
            and spec.information == "full")


def first_targets(ep: Episode, policy: Policy, protocol: str, record_steps: bool) -> np.ndarray | None:
    """The t=0 targets (k,), -1 = none, of greedy, optimal and min-sum, resolved in the kernel.

    The same targets as ``ep.rank_and_resolve`` (the policy's rankings, serial
    dictatorship), counted as that many "ok" answers. Optimal and min-sum solve
    the team matrix (at t=0 the agent-goal matrix) once, as their policy does,
    and rank their own goal first, then by distance. None for any other policy,
    under restricted information (optimal/min-sum), with step records or the
    two-round protocol: then the policy is asked.
    """
    if not ENABLED or protocol != "one-round" or record_steps or type(policy) is not _classical_class(policy.name):
        return None
    matrix = ep.dist.matrix
    k, n_goals = matrix.shape
    agents = np.flatnonzero(ep.state.active)
    own = np.full(agents.size, -1, dtype=np.int64)
    if policy.name in ("optimal", "min-sum") and policy.information == "full":
        goal_of = type(policy).solver(ep.state.matrix()).goal_of  # type: ignore[attr-defined]
        goals = np.asarray(ep.state.remaining, dtype=np.int64)
        own = np.where(goal_of >= 0, goals[np.maximum(goal_of, 0)], -1).astype(np.int64)
    elif policy.name != "greedy":
        return None
    targets = np.full(k, -1, dtype=np.int64)
    remaining = np.zeros(n_goals, dtype=np.bool_)
    remaining[ep.state.remaining] = True
    # At t=0 every agent is on its start cell, whose distances to the goals are its row of the matrix.
    _kernels()[2](matrix, np.arange(k, dtype=np.int64), agents.astype(np.int64), agents.size, remaining, own,
                  targets, np.zeros(n_goals, dtype=np.int64), 1)
    ep.statuses["ok"] += int(agents.size)
    for i in agents.tolist():
        ep.state.choices[i].append(int(targets[i]))
    return targets


class _Board:
    """Per-world arrays of the kernels, shared by every episode on one :class:`Distances`."""

    def __init__(self, dist: Distances) -> None:
        sc = dist.scenario
        n, g = sc.size, sc.goals.shape[0]
        self.n_goals = g
        self._cellmajor: np.ndarray | None = dist.cellmajor
        #: Whether moves read the cell-major copy (``Distances(layout="cell")``: no goal-major fields made).
        self.cm_moves = self._cellmajor is not None
        if self._cellmajor is not None:
            self.fields = np.zeros((0, n * n), dtype=self._cellmajor.dtype)  # unread
        else:
            self.fields = dist.fields.reshape(g, n * n)
        self.nbr: np.ndarray = _kernels()[0](np.ascontiguousarray(~sc.obstacles))
        self.goal_at = np.full(n * n, -1, dtype=np.int64)
        self.goal_at[sc.goals[:, 0] * n + sc.goals[:, 1]] = np.arange(g)
        self.start = (sc.agents[:, 0] * n + sc.agents[:, 1]).astype(np.int64)

    @property
    def cellmajor(self) -> np.ndarray:
        """``(N*N, goals)``: the distances from each cell to every goal (a transposed copy, made once)."""
        if self._cellmajor is None:
            out = np.empty(self.fields.shape[::-1], dtype=self.fields.dtype)
            transpose = _kernels()[1]
            threads = min(os.cpu_count() or 1, max(1, self.fields.size // (1 << 22)))
            if threads > 1:  # the kernel releases the GIL: one block of cells per thread
                bounds = np.linspace(0, out.shape[0], threads + 1).astype(int).tolist()
                with ThreadPoolExecutor(threads) as pool:
                    list(pool.map(lambda ab: transpose(self.fields, out, ab[0], ab[1]),
                                  zip(bounds[:-1], bounds[1:], strict=True)))
            else:
                transpose(self.fields, out, 0, out.shape[0])
            self._cellmajor = out
        return self._cellmajor


_BOARDS: weakref.WeakKeyDictionary[Distances, _Board] = weakref.WeakKeyDictionary()


def _board(dist: Distances) -> _Board:
    from .episode import per_distances

    return per_distances(_BOARDS, dist, _Board)


def run_reference(ep: Episode, policy: Policy, *, ranking: str, max_steps: int, lost_target: str) -> KernelRun:
    """The reference step loop of ``run_episode`` for a strategy :func:`covers` accepts.

    ``ep.state.targets`` holds the t=0 targets the policy's own ranking gave.
    """
    _, _, resolve, advance, run = _kernels()
    board = _board(ep.dist)
    n = ep.sc.size
    every = ranking == "every-step"
    fields = board.fields
    cellmajor = board.cellmajor if every or board.cm_moves else fields[:0].T  # unread when ranking once
    targets = np.asarray(ep.state.targets, dtype=np.int64).copy()
    greedy = every and policy.name == "greedy"
    stand = ranking == "once" and lost_target == "stand"
    if not every or greedy:
        history, arrivals, finished_on, t, n_act, collisions, ranked = run(
            board.nbr, fields, cellmajor, board.goal_at, board.start, targets, max_steps, greedy, stand,
            board.cm_moves)
    else:
        history, arrivals, finished_on, t, n_act, collisions, ranked = _run_solver(
            board, type(policy).solver, cellmajor, targets, max_steps, resolve, advance)  # type: ignore[attr-defined]

    rows, cols = np.divmod(history.T, n)  # (k, t + 1) each
    arr = arrivals.tolist()
    fin = finished_on.tolist()
    paths = []
    for i, a in enumerate(arr):
        end = (t if a < 0 else a) + 1
        paths.append(list(zip(rows[i, :end].tolist(), cols[i, :end].tolist(), strict=True)))
    return KernelRun(
        t=t,
        failed=n_act > 0,
        collisions=int(collisions),
        ranked=int(ranked),
        arrivals=[None if a < 0 else a for a in arr],
        finished_on=[None if g < 0 else g for g in fin],
        paths=paths,
    )


def _run_solver(board: _Board, solver: Any, cellmajor: np.ndarray, targets: np.ndarray, max_steps: int,
                resolve: Any, advance: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, int, int, int, int]:
    """Optimal / min-sum ranked every step: one solver call per step, the rest compiled.

    Every agent solves the same active-agents x remaining-goals problem and ranks
    its own goal first, then by distance (``SolverPolicy.rank``); the kernel
    resolves those rankings by serial dictatorship and steps.
    """
    k = board.start.shape[0]
    n_goals = board.n_goals
    pos = board.start.copy()
    act = np.arange(k, dtype=np.int64)
    remaining = np.ones(n_goals, dtype=np.bool_)
    arrivals = np.full(k, -1, dtype=np.int64)
    finished_on = np.full(k, -1, dtype=np.int64)
    occ = np.zeros(board.nbr.shape[0], dtype=np.int64)
    prop = np.zeros(board.nbr.shape[0], dtype=np.int64)
    taken = np.zeros(n_goals, dtype=np.int64)
    own = np.full(k, -1, dtype=np.int64)
    counts = np.zeros(2, dtype=np.int64)
    hist = np.empty((1, k), dtype=np.int64)
    history = [board.start[None, :]]
    t, n_act = 0, k
    while n_act and t < max_steps:
        if t > 0:
            agents = act[:n_act]
            goals = np.flatnonzero(remaining)
            # The team matrix (active agents x remaining goals), as EpisodeState.matrix() gives it.
            goal_of = solver(np.ascontiguousarray(cellmajor[pos[agents][:, None], goals])).goal_of
            own[:n_act] = np.where(goal_of >= 0, goals[np.maximum(goal_of, 0)], -1)
            resolve(cellmajor, pos, act, n_act, remaining, own, targets, taken, t + 1)
            own[:n_act] = -1
            counts[1] += n_act
        t1, n_act = advance(board.nbr, board.fields, cellmajor, board.goal_at, pos, act, n_act, remaining, targets,
                            arrivals, finished_on, t, t + 1, False, False, board.cm_moves, occ, prop, taken, own,
                            hist, counts)
        history.append(hist[: t1 - t].copy())
        t = t1
    return np.concatenate(history), arrivals, finished_on, t, n_act, int(counts[0]), int(counts[1])
