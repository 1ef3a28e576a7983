"""Lifelong episodes: a closed-loop task pool, a scheduler, PIBT moves and a fixed horizon (issue 20).

The problem is a scenario with a task list (:mod:`goalassign.tasks`, e.g. a LoRR
problem read by :mod:`goalassign.lorr`): agents on their start cells, tasks in
list order, ``task_pool`` of them revealed at any time. For ``horizon`` steps:

1. **Assign.** Free agents (no task) and open tasks (revealed, nobody's) are
   matched by the scheduler. The cost of agent ``a`` for task ``j`` is the summed
   BFS distance ``a -> errand 1 -> ... -> last errand``. With ``reassign:
   never`` (the default) an assignment is kept until the task is finished. With
   ``until-pickup``, whenever a task finished (and at step 0) the scheduler
   re-solves free and not-yet-picked-up agents (no errand reached yet) x open
   and not-yet-picked-up tasks, a pair that moves a task to another agent or an
   agent to another task costing ``switch_penalty`` more (1 by default: a tie
   keeps what is held); each held task that changes hands (or goes back to the
   pool) counts as one reassignment.
2. **Move**, by ``execution``:

   ``pibt`` (the default)
       Every agent takes one PIBT step (:mod:`goalassign.pibt`) towards its
       current errand (a free agent has no target and prefers to stay, but may
       be pushed); priorities are the steps since the agent last got or
       finished a task. Ties between equally near cells are broken by seeded
       noise, so one seed gives one episode. No conflict can occur.
   ``reference``
       The paper's move-and-collide rules (:func:`reference_step`, the same
       neighbour choice and tie order as
       :func:`goalassign.execution.rules.step_reference`): an agent with a task
       proposes the free neighbour nearest its errand, a lower-numbered
       agent's proposal wins a contested cell and the loser stays
       (``collisions``). An agent without a task is off the board, as a
       finished agent of the paper's rules is: it stays where it is and blocks
       nobody, so an agent with a task may step onto its cell (counted in
       ``conflicts``: under these rules they are the rules' own, not a bug).
       One departure from the paper: an agent finishes only its own errands,
       never another agent's goal it steps on (a task is its agent's).

   ``mapf`` (or any other name) is refused: it does not run task pools.
3. **Finish.** An agent on its current errand's cell after the move has done
   that errand; after the last one the task is finished, the agent is free, and
   the next task of the list is revealed (so the pool holds ``task_pool`` open or
   running tasks while the list lasts).

Tasks may share cells, and a cell may be an errand any number of times. A
step is checked for vertex and swap conflicts and for moves that are not to a
neighbour (:func:`count_conflicts`); PIBT makes none, and ``conflicts`` in the
stats says so rather than assuming it. :meth:`LifelongRun.log` gives each
task's reveal step, agent and finish step (:class:`TaskLog`).

Schedulers (:data:`SCHEDULERS`), all over free agents x open tasks, re-solved
at every step in which both exist (the free set or the pool changed):

``greedy``
    The paper's greedy rule: each free agent in index order takes the open task
    whose **first** errand is nearest (ties: the earlier task).
``lorr-greedy``
    The LoRR start kit's default: each free agent in index order takes the open
    task of least whole cost (ties: the earlier task).

    Both serial rules run by groups of tasks with one first errand
    (:func:`serial_grouped`: agents x distinct first errands, never the agents x
    tasks matrix), with the same choices as the matrix rule.
``optimal``
    The bottleneck assignment (least largest cost, ties by least sum:
    :func:`goalassign.solvers.optimal_sparse`, the bottleneck search of
    :func:`goalassign.solvers.optimal` with a sparse min-sum matching over the
    pairs at or below the bottleneck), as many pairs as the smaller side.
``min-sum``
    The least total cost (:func:`goalassign.solvers.min_sum`).
``auction``, ``cbaa``
    The decentralized protocols of :mod:`goalassign.policies.decentralized`
    (Bertsekas' auction, exactly min-sum; the consensus-based auction), each
    agent bidding from its own cost row, with their broadcasts counted in
    ``messages`` and their rounds in ``message_rounds``. When free agents
    outnumber open tasks the matrix is transposed (the tasks' side bids).
    Both run in Python, bid by bid: fine for hundreds of agents, slow for the
    first step of thousands.

Distances come from a :class:`~goalassign.fieldcache.FieldCache` (fields of
errand cells on demand, bounded in bytes): each task's inner length (errand 1
to the last) is computed once, when it is revealed, from the fields of its
first errand and of every other later one (:meth:`LifelongRun._inner`); the
agents' costs read the fields of the open tasks' distinct first errands in
chunks of half the cache (:meth:`LifelongRun._near`). One step needs the fields
of all the agents' current errands at once; a cache too small for them raises
:class:`~goalassign.fieldcache.CacheTooSmall`.

Not modelled (``docs/beyond.md``): rotations and their ticks, footprints and
delays.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, fields

import numpy as np

from .fieldcache import FieldCache
from .pibt import Pibt, elapsed_priorities, neighbour_table
from .records import TaskPoolStats
from .tasks import TaskSet, task_set
from .vocab import (
    DEFAULT_FIELD_CACHE_BYTES,
    DEFAULT_HORIZON,
    DEFAULT_LIFELONG_EXECUTION,
    DEFAULT_LIFELONG_SCHEDULER,
    DEFAULT_REASSIGN,
    DEFAULT_SWITCH_PENALTY,
    LIFELONG_EXECUTIONS,
    LIFELONG_POLICIES,
    REASSIGNS,
    LifelongExecution,
    LifelongPolicy,
    Reassign,
)
from .world import Scenario, ScenarioError

#: Who gets which task (:data:`goalassign.vocab.LifelongPolicy`).
Scheduler = LifelongPolicy
SCHEDULERS: tuple[str, ...] = LIFELONG_POLICIES
#: How agents move: collision-free PIBT, or the paper's reference rules (collisions allowed and counted).
Execution = LifelongExecution
EXECUTIONS: tuple[str, ...] = LIFELONG_EXECUTIONS
#: Cost of an unreachable pair in the schedulers' matrices (the solvers' UNREACHABLE).
UNREACHABLE = -1


@dataclass(frozen=True)
class LifelongOptions:
    """How a lifelong episode runs: ``horizon`` steps, a scheduler, the field cache's limit, the tie seed."""

    horizon: int = DEFAULT_HORIZON
    scheduler: Scheduler = DEFAULT_LIFELONG_SCHEDULER
    field_limit_bytes: int = DEFAULT_FIELD_CACHE_BYTES
    seed: int = 0
    #: Check every step for conflicts (cheap: a few vectorised passes).
    check_conflicts: bool = True
    #: ``until-pickup``: tasks whose agent has not reached errand 1 are re-assigned with the others.
    reassign: Reassign = DEFAULT_REASSIGN
    #: Added to the cost of a pair that moves a task to another agent or an agent to another task.
    switch_penalty: int = DEFAULT_SWITCH_PENALTY
    #: ``pibt`` (collision-free) or ``reference`` (the paper's move-and-collide rules, :func:`reference_step`).
    execution: Execution = DEFAULT_LIFELONG_EXECUTION

    def __post_init__(self) -> None:
        if self.execution not in EXECUTIONS:
            raise ValueError(f"execution {self.execution} does not run task pools: use pibt or reference")
        if self.horizon < 1:
            raise ValueError(f"horizon must be >= 1, got {self.horizon}")
        if self.scheduler not in SCHEDULERS:
            raise ValueError(f"unknown scheduler {self.scheduler!r}; choose from {', '.join(SCHEDULERS)}")
        if self.reassign not in REASSIGNS:
            raise ValueError(f"unknown reassign {self.reassign!r}; choose from {', '.join(REASSIGNS)}")
        if self.switch_penalty < 0:
            raise ValueError(f"switch_penalty must be >= 0, got {self.switch_penalty}")


@dataclass(frozen=True)
class LifelongStats(TaskPoolStats):
    """What one lifelong episode did: the stored part (:class:`~goalassign.records.TaskPoolStats`: tasks and
    errands finished, throughput, service times, idle agent-steps, reassignments, conflicts, fallbacks,
    messages, step times, fields, the pool's ``size`` and the horizon) and how it ran.

    ``conflicts`` are the vertex conflicts, swaps and illegal moves of the per-step check: 0 under PIBT; under
    ``reference`` an agent with a task may step onto the cell of one without (off the board), and each such
    shared cell counts. ``fallbacks``: scheduler calls whose exact solver found no complete matching and fell
    back to lorr-greedy.
    """

    scheduler: str
    #: ``pibt`` or ``reference`` (:class:`LifelongOptions`): under ``reference`` conflicts are the rules' own.
    execution: str
    agents: int
    #: ``reference``: moves lost to a lower-numbered agent proposing the same cell (the paper's collisions,
    #: one per losing agent); 0 under PIBT.
    collisions: int
    wall_s: float
    field_cache: str
    notes: str

    @property
    def task_pool(self) -> int:
        """The pool's size (revealed tasks at any time while the list lasts)."""
        return self.size

    def part(self) -> TaskPoolStats:
        """The stored part of an episode's :class:`~goalassign.records.EpisodeStats`."""
        return TaskPoolStats(**{f.name: getattr(self, f.name) for f in fields(TaskPoolStats)})

    def to_dict(self) -> dict[str, object]:
        """Every field (the pool's size as ``task_pool``), for ``goalassign lifelong --json``."""
        out = asdict(self)
        out["task_pool"] = out.pop("size")
        return out


@dataclass(frozen=True, eq=False)
class TaskLog:
    """What happened to each task of the list, in list order (-1: not yet / never).

    ``revealed``: the step it was revealed; ``agent``: the agent that holds it now or finished it;
    ``finished``: the step it was finished (its agent stood on the last errand after that step's move).
    """

    revealed: np.ndarray
    agent: np.ndarray
    finished: np.ndarray


def count_conflicts(pos: np.ndarray, nxt: np.ndarray, nbr: np.ndarray) -> int:
    """Vertex conflicts + swaps + moves that are neither a stay nor to a neighbour, of one step.

    ``pos`` and ``nxt`` are flat cells of the graph whose neighbour table is ``nbr``. Sorting, not per-cell
    arrays: O(n log n) for n agents whatever the map's size (a 2.5-million-cell map, 10,000 agents).
    """
    n = pos.shape[0]
    vertex = n - int(np.unique(nxt).size)
    moved = np.flatnonzero(nxt != pos)
    legal = (nbr[pos[moved]] == nxt[moved, None]).any(axis=1)
    order = np.argsort(pos, kind="stable")
    k = np.searchsorted(pos[order], nxt[moved], side="right") - 1  # the last agent on the cell moved into
    j = order[np.maximum(k, 0)]
    swaps = int(((k >= 0) & (pos[j] == nxt[moved]) & (j != moved) & (nxt[j] == pos[moved])).sum())
    return int(vertex + swaps // 2 + int((~legal).sum()))


def reference_step(pos: np.ndarray, nbr: np.ndarray, dist: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, int]:
    """One step of the paper's reference rules (``docs/semantics.md``, :func:`goalassign.execution.rules.step_reference`
    and :func:`~goalassign.execution.rules.collide`) over flat cells: the next cell of every agent and the
    collisions counted.

    ``target[i]`` is the row of ``dist`` agent ``i`` heads for, -1 for an agent without a task, which is off
    the board (as a finished agent of the paper's rules): it neither moves nor blocks. An agent with a task
    proposes the neighbour (``nbr`` order: up, down, left, right) not held at the start of the step by an
    agent with a task that is nearest its target, even when farther than its own cell, the first in that
    order on ties, never one from which the target is unreachable; with none it stays. In index order each
    proposal stands unless a lower-numbered agent proposed that cell (a collision: the agent stays).
    """
    nxt = np.array(pos, dtype=np.int64, copy=True)
    busy = np.flatnonzero(target >= 0)
    if busy.size == 0:
        return nxt, 0
    held = np.zeros(nbr.shape[0], dtype=bool)
    held[pos[busy]] = True
    cand = nbr[pos[busy]]  # (b, 4), -1: no neighbour
    ok = cand >= 0
    ok[ok] = ~held[cand[ok]]
    far = np.iinfo(np.int64).max
    d = np.full(cand.shape, far, dtype=np.int64)
    rows = np.broadcast_to(target[busy][:, None], cand.shape)
    d[ok] = dist[rows[ok], cand[ok]]
    d[d < 0] = far  # an unreachable neighbour is never taken
    best = np.argmin(d, axis=1)  # the first of the nearest, in up, down, left, right order
    has = d[np.arange(busy.size), best] < far
    movers, to = busy[has], cand[has, best[has]]  # movers in index order
    _, first = np.unique(to, return_index=True)  # the lowest-numbered proposer of each cell wins it
    nxt[movers[first]] = to[first]
    return nxt, int(movers.size - first.size)


class TaskPool:
    """The closed-loop pool: the first ``pool`` tasks revealed at step 0, one more (in list order) per finish."""

    def __init__(self, tasks: TaskSet) -> None:
        self.tasks = tasks
        m = tasks.count
        self.revealed = min(tasks.pool, m)
        self.reveal_t = np.full(m, -1, dtype=np.int64)
        self.reveal_t[: self.revealed] = 0
        self.is_open = np.zeros(m, dtype=bool)
        self.is_open[: self.revealed] = True

    def open_tasks(self) -> np.ndarray:
        """Revealed tasks nobody has taken, in list order."""
        return np.flatnonzero(self.is_open[: self.revealed])

    def take(self, task: np.ndarray) -> None:
        self.is_open[task] = False

    def finished(self, t: int) -> int | None:
        """A task finished at step ``t``: reveal the next one (its index, or None when the list is done)."""
        if self.revealed >= self.tasks.count:
            return None
        j = self.revealed
        self.is_open[j] = True
        self.reveal_t[j] = t
        self.revealed += 1
        return j


def _serial(cost: np.ndarray) -> np.ndarray:
    """Each row in order takes its cheapest column not taken yet (ties: the lowest); -1 when none is left.

    Works in ``cost``'s own integer type (an int32 matrix of 10,000 x 15,000 is 0.6 GB, not 1.2).
    """
    a, o = cost.shape
    kind = cost.dtype if np.issubdtype(cost.dtype, np.signedinteger) else np.dtype(np.int64)
    big = np.iinfo(kind).max
    work = np.where(cost < 0, kind.type(big), cost).astype(kind, copy=False)
    out = np.full(a, -1, dtype=np.int64)
    for i in range(a):
        j = int(np.argmin(work[i]))
        if work[i, j] == big:
            continue
        out[i] = j
        work[:, j] = big
    return out


def serial_grouped(near: np.ndarray, group: np.ndarray, inner: np.ndarray) -> np.ndarray:
    """:func:`_serial` of the ``(A, O)`` matrix ``near[group].T + inner`` without building it.

    ``near``: ``(G, A)`` cost of each agent to each of ``G`` groups (the distinct first errands), -1
    unreachable; ``group``: ``(O,)`` the group of each column (task); ``inner``: ``(O,)`` each column's
    added cost, -1 unreachable (a column unreachable when either is). Columns of one group differ only by
    ``inner``, so each row needs only every group's cheapest column not taken yet (least ``inner``, then the
    lowest index): O(A x G) instead of O(A x O); ties fall as in :func:`_serial` (the lowest column).
    """
    g_count, a_count = near.shape
    o_count = group.shape[0]
    none = np.int64(1) << 61  # "no column" / "unreachable": any sum of two real costs is below it
    cols = np.lexsort((np.arange(o_count), inner, group))  # by group, then inner, then index
    cols = cols[inner[cols] >= 0]
    starts = np.searchsorted(group[cols], np.arange(g_count + 1))
    ptr, ends = starts[:-1].copy(), starts[1:]
    inner64 = inner.astype(np.int64)
    has = ptr < ends
    first_col = cols[np.where(has, ptr, 0)] if cols.size else np.zeros(g_count, dtype=np.int64)
    best_col = np.where(has, first_col, none)
    best_inner = np.where(has, inner64[first_col], none)
    costs = np.where(near < 0, none, near).astype(np.int64).T  # (A, G)
    out = np.full(a_count, -1, dtype=np.int64)
    for a in range(a_count):
        tot = costs[a] + best_inner
        low = tot.min()
        if low >= none:
            continue
        tied = np.flatnonzero(tot == low)
        g = int(tied[np.argmin(best_col[tied])]) if tied.size > 1 else int(tied[0])
        out[a] = best_col[g]
        ptr[g] += 1
        if ptr[g] < ends[g]:
            c = int(cols[ptr[g]])
            best_col[g], best_inner[g] = c, inner64[c]
        else:
            best_col[g] = best_inner[g] = none
    return out


def _solve(cost: np.ndarray, scheduler: str) -> tuple[np.ndarray, bool]:
    """Column of each row under an exact solver (``optimal`` / ``min-sum``), -1 unmatched; False if it fell back."""
    from .solvers import min_sum, optimal_sparse

    solver = optimal_sparse if scheduler == "optimal" else min_sum
    rows_first = cost.shape[0] <= cost.shape[1]
    m = cost if rows_first else cost.T
    res = solver(m)
    if not res.feasible:
        return _serial(cost), False
    if rows_first:
        return res.goal_of.astype(np.int64), True
    out = np.full(cost.shape[0], -1, dtype=np.int64)
    out[res.goal_of] = np.arange(m.shape[0])
    return out, True


def protocol_schedule(scheduler: str, whole: np.ndarray) -> tuple[np.ndarray, int, int]:
    """The task column of each free agent (-1: none) by ``auction`` or ``cbaa``, with messages and rounds."""
    from .policies.decentralized import auction, cbaa

    rows_first = whole.shape[0] <= whole.shape[1]
    res = (auction if scheduler == "auction" else cbaa)(whole if rows_first else whole.T)
    goal_of = np.asarray(res.assignment.goal_of, dtype=np.int64)
    if rows_first:
        col = goal_of.copy()
    else:
        col = np.full(whole.shape[0], -1, dtype=np.int64)
        got = goal_of >= 0
        col[goal_of[got]] = np.flatnonzero(got)
    matched = np.flatnonzero(col >= 0)
    col[matched[whole[matched, col[matched]] < 0]] = -1  # a pair with no path is no assignment
    return col, int(res.messages), int(res.rounds)


def schedule(scheduler: str, first: np.ndarray, whole: np.ndarray) -> tuple[np.ndarray, bool]:
    """The task column of each free agent (-1: none) from the ``(A, O)`` first-errand and whole costs."""
    if scheduler == "greedy":
        return _serial(first), True
    if scheduler == "lorr-greedy":
        return _serial(whole), True
    return _solve(whole, scheduler)


class LifelongRun:
    """One lifelong episode's state (module docstring); :meth:`step` advances it, :meth:`stats` sums it up."""

    def __init__(self, scenario: Scenario, options: LifelongOptions, tasks: TaskSet | None = None) -> None:
        ts = tasks if tasks is not None else task_set(scenario)
        if ts is None:
            raise ScenarioError("the scenario has no task list (meta.lifelong): not a lifelong problem")
        self.opts, self.tasks = options, ts
        self.cache = FieldCache(scenario.obstacles, options.field_limit_bytes)
        self.nbr = neighbour_table(self.cache.box)
        self.pibt = Pibt(self.nbr)
        self.pool = TaskPool(ts)
        n = scenario.k
        self.pos = self.cache.local(scenario.agents)
        self.task_of = np.full(n, -1, dtype=np.int64)
        self.errand = np.zeros(n, dtype=np.int64)
        self.elapsed = np.zeros(n, dtype=np.int64)
        self.inner = np.full(ts.count, -2, dtype=np.int64)  # -2: not computed yet; -1: unreachable
        self.local_cells = self.cache.local(ts.cells)
        self.rng = np.random.default_rng(options.seed)
        self.t = 0
        self.finished = self.errands = self.idle = self.conflicts = self.fallbacks = self.reassignments = 0
        self.collisions = 0
        self.messages = self.message_rounds = 0
        self._changed = True  # the free set or the pool changed since the last until-pickup solve
        self.service: list[int] = []
        self.done_by = np.full(ts.count, -1, dtype=np.int64)
        self.done_t = np.full(ts.count, -1, dtype=np.int64)
        self.step_s: list[float] = []

    def _inner(self, tasks: np.ndarray) -> None:
        """Inner lengths (errand 1 -> last) of ``tasks`` not computed yet.

        Errand 1 -> 2 is read from errand 1's field (which the agents' costs need anyway, and which many
        tasks share), 2 -> 3 and 3 -> 4 from errand 3's, 4 -> 5 and 5 -> 6 from errand 5's, and so on: a
        two-errand task costs no new field when it is revealed, a three-errand task one (its last errand's,
        which its agent will head for).
        """
        todo = tasks[self.inner[tasks] == -2]
        off = self.tasks.offsets
        pairs = []  # (errand whose field is read, the other errand, task) per consecutive pair, as cell indices
        for j in todo.tolist():
            base = int(off[j])
            for e in range(int(off[j + 1]) - base - 1):
                src, other = (e, e + 1) if e % 2 == 0 else (e + 1, e)
                pairs.append((base + src, base + other, j))
        self.inner[todo] = 0
        chunk = max(1, self.cache.capacity // 2)
        for c0 in range(0, len(pairs), chunk):
            part = np.asarray(pairs[c0 : c0 + chunk], dtype=np.int64).reshape(-1, 3)
            rows = self.cache.rows(self.tasks.cells[part[:, 0]])
            d = self.cache.slab[rows, self.local_cells[part[:, 1]]].astype(np.int64)
            for j, v in zip(part[:, 2].tolist(), d.tolist(), strict=True):
                self.inner[j] = -1 if v < 0 or self.inner[j] < 0 else self.inner[j] + v

    def _near(self, free: np.ndarray, open_: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Costs of free agents to the distinct first errands of open tasks, and each task's group and inner.

        ``(G, A)`` distances to the ``G`` distinct first errands, the ``(O,)`` group of each open task and its
        ``(O,)`` inner length (-1 unreachable). One field per distinct first errand, read at the free agents'
        cells in chunks of half the cache (so a pool with more distinct first errands than the cache holds
        is read, at the price of recomputing evicted fields later); int32 where the fields are int8/int16,
        else int64.
        """
        self._inner(open_)
        kind = np.int32 if self.cache.dtype.itemsize <= 2 else np.int64
        firsts = self.tasks.offsets[open_]
        _, one, which = np.unique(self.local_cells[firsts], return_index=True, return_inverse=True)
        cells, at = self.tasks.cells[firsts[one]], self.pos[free][None, :]
        near = np.empty((one.size, free.size), dtype=kind)
        chunk = max(1, self.cache.capacity // 2)
        for c0 in range(0, one.size, chunk):
            rows = self.cache.rows(cells[c0 : c0 + chunk])
            near[c0 : c0 + chunk] = self.cache.slab[rows[:, None], at]
        return near, which.ravel().astype(np.int64), self.inner[open_].astype(kind)

    def _costs(self, free: np.ndarray, open_: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(A, O)`` costs of free agents for open tasks: to the first errand, and the whole chain."""
        near, which, inner = self._near(free, open_)
        first = near[which].T
        whole = np.where((first < 0) | (inner[None, :] < 0), near.dtype.type(UNREACHABLE), first + inner[None, :])
        return first, whole

    def _schedule(self, first: np.ndarray, whole: np.ndarray) -> np.ndarray:
        """The scheduler's task column per agent row, its fallbacks and messages counted."""
        if self.opts.scheduler in ("auction", "cbaa"):
            col, messages, rounds = protocol_schedule(self.opts.scheduler, whole.astype(np.int64))
            self.messages += messages
            self.message_rounds += rounds
            return col
        col, exact = schedule(self.opts.scheduler, first, whole)
        self.fallbacks += int(not exact)
        return col

    def _reassign(self) -> None:
        """``until-pickup``: free and not-yet-picked-up agents x open and not-yet-picked-up tasks, re-solved
        when a task finished (or at step 0), a switch costing ``switch_penalty`` more."""
        if not self._changed:
            return
        self._changed = False
        held_by = (self.task_of >= 0) & (self.errand == 0)
        agents = np.flatnonzero((self.task_of < 0) | held_by)
        tasks = np.union1d(self.pool.open_tasks(), self.task_of[held_by])
        if agents.size == 0 or tasks.size == 0:
            return
        first, whole = self._costs(agents, tasks)
        held = self.task_of[agents]
        holder = np.full(tasks.size, -1, dtype=np.int64)
        mine = held >= 0
        holder[np.searchsorted(tasks, held[mine])] = agents[mine]
        switch = ((held[:, None] >= 0) & (held[:, None] != tasks[None, :])) | (
            (holder[None, :] >= 0) & (holder[None, :] != agents[:, None]))
        pen = np.where(switch, self.opts.switch_penalty, 0)
        col = self._schedule(np.where(first >= 0, first + pen, first), np.where(whole >= 0, whole + pen, whole))
        new = np.where(col >= 0, tasks[np.maximum(col, 0)], -1)
        kept = new == held
        self.reassignments += int((mine & ~kept).sum())  # each held task that changes hands (or goes back)
        moved = agents[~kept]
        self.task_of[moved] = new[~kept]
        self.errand[moved] = 0
        self.elapsed[moved[new[~kept] >= 0]] = 0  # a new task restarts the clock; losing one does not
        self.pool.is_open[tasks] = True
        self.pool.take(new[new >= 0])

    def _assign(self) -> None:
        if self.opts.reassign == "until-pickup":
            self._reassign()
            return
        free = np.flatnonzero(self.task_of < 0)
        open_ = self.pool.open_tasks()
        if free.size == 0 or open_.size == 0:
            return
        if self.opts.scheduler in ("greedy", "lorr-greedy"):  # serial: by groups, no (A, O) matrix
            near, which, inner = self._near(free, open_)
            col = serial_grouped(near, which, inner if self.opts.scheduler == "lorr-greedy" else 0 * inner)
        else:
            col = self._schedule(*self._costs(free, open_))
        got = col >= 0
        agents, tasks = free[got], open_[col[got]]
        self.task_of[agents] = tasks
        self.errand[agents] = 0
        self.elapsed[agents] = 0
        self.pool.take(tasks)

    def _targets(self) -> tuple[np.ndarray, np.ndarray]:
        """Each agent's slab row (-1: free) and the box cell of its current errand (-1: free)."""
        busy = np.flatnonzero(self.task_of >= 0)
        idx = self.tasks.offsets[self.task_of[busy]] + self.errand[busy]
        rows = np.full(self.pos.shape[0], -1, dtype=np.int64)
        cell = np.full(self.pos.shape[0], -1, dtype=np.int64)
        if busy.size:
            rows[busy] = self.cache.rows(self.tasks.cells[idx])
            cell[busy] = self.local_cells[idx]
        return rows, cell

    def _finish(self, cell: np.ndarray) -> None:
        """Errands done on arrival; a finished task frees its agent and reveals the next task."""
        t = self.t
        for i in np.flatnonzero((cell >= 0) & (self.pos == cell)).tolist():
            self.errands += 1
            self.errand[i] += 1
            j = int(self.task_of[i])
            if self.errand[i] == self.tasks.offsets[j + 1] - self.tasks.offsets[j]:
                self.finished += 1
                self.service.append(t - int(self.pool.reveal_t[j]))
                self.done_by[j], self.done_t[j] = i, t
                self.task_of[i] = -1
                self.errand[i] = 0
                self.elapsed[i] = 0
                self.pool.finished(t)
                self._changed = True

    def _move(self, rows: np.ndarray) -> np.ndarray:
        """Every agent's next cell under the options' execution (PIBT, or the reference rules)."""
        if self.opts.execution == "reference":
            nxt, collided = reference_step(self.pos, self.nbr, self.cache.slab, rows)
            self.collisions += collided
            return nxt
        n = self.pos.shape[0]
        return self.pibt.step(self.pos, self.cache.slab, rows, elapsed_priorities(self.elapsed),
                              self.rng.random((n, 5)))

    def step(self) -> None:
        """One step: assign, move (PIBT or the reference rules), check, finish."""
        t0 = time.perf_counter()
        self._assign()
        rows, cell = self._targets()
        nxt = self._move(rows)
        if self.opts.check_conflicts:
            self.conflicts += count_conflicts(self.pos, nxt, self.nbr)
        self.pos = nxt
        self.t += 1
        self.elapsed += 1
        self.idle += int((rows < 0).sum())
        self._finish(cell)
        self.step_s.append(time.perf_counter() - t0)

    def log(self) -> TaskLog:
        """Each task's reveal step, finishing agent and finish step so far (copies)."""
        agent = self.done_by.copy()
        busy = np.flatnonzero(self.task_of >= 0)
        agent[self.task_of[busy]] = busy
        return TaskLog(self.pool.reveal_t.copy(), agent, self.done_t.copy())

    def stats(self) -> LifelongStats:
        steps = np.asarray(self.step_s) * 1000 if self.step_s else np.zeros(1)
        return LifelongStats(
            scheduler=self.opts.scheduler, execution=self.opts.execution, agents=int(self.pos.shape[0]), size=self.tasks.pool,
            horizon=self.t, tasks_finished=self.finished, errands_finished=self.errands,
            throughput=self.finished / max(1, self.t),
            service_mean=float(np.mean(self.service)) if self.service else None,
            service_max=max(self.service) if self.service else None,
            idle_agent_steps=self.idle, reassignments=self.reassignments, conflicts=self.conflicts,
            collisions=self.collisions,
            fallbacks=self.fallbacks, messages=self.messages, message_rounds=self.message_rounds,
            step_ms_mean=float(steps.mean()), step_ms_max=float(steps.max()), wall_s=float(steps.sum() / 1000),
            fields_computed=self.cache.misses, field_cache=self.cache.describe(), notes=self.tasks.notes,
        )


def run_lifelong(scenario: Scenario, options: LifelongOptions | None = None,
                 tasks: TaskSet | None = None) -> LifelongStats:
    """Run one lifelong episode of ``options.horizon`` steps (module docstring) and return its stats."""
    opts = options or LifelongOptions()
    run = LifelongRun(scenario, opts, tasks)
    for _ in range(opts.horizon):
        run.step()
    return run.stats()
