"""Collision-free execution: conflict-free paths for a fixed assignment (pymapf), checked by us.

:func:`plan_paths` hands the t=0 assignment to a MAPF solver of ``pymapf``
(``lacam`` by default; ``pibt``, ``cbs``, ``prioritized``) and validates the
answer with :func:`check_plan`, our own checker: an invalid plan is a failure
with an error, never a result. Rules: each timestep every agent waits or moves
to a 4-neighbour inside the grid and off obstacles; no two agents share a cell
at the same timestep (vertex conflict) and no two agents trade cells in one
step (swap conflict); every agent starts on its start cell and ends on its
goal, where it stays (a path shorter than the makespan means "waits on its
last cell").

Coordinates: our cells are ``(row, col)`` with row 0 at the **bottom**;
pymapf's :class:`~pymapf.GridMap` is indexed ``grid[row][col]`` with row 0 at
the **top** (its drawings put row 0 first). We convert explicitly with
:func:`to_pymapf` / :func:`from_pymapf` (``row' = size - 1 - row``), so plots
made by pymapf look like ours; the checker runs in our coordinates, so a
conversion mistake could only ever show up as a rejected plan.

Speed: pymapf's PIBT and LaCAM build a pure-Python Dijkstra table per agent,
which dominates at hundreds of agents on 256x256. While they run we substitute
a distance oracle backed by our numba BFS fields (same exact distances; the
substitute checks it is asked about the very goals it holds, else pymapf's own
is used). CBS and prioritized planning stay as pymapf ships them and are meant
for small instances; a wall-clock ``time_limit`` applies to every solver (for
prioritized planning it is checked between agents).

The makespan is the last arrival (the time from which every agent stays on its
goal) and the sum of costs is the sum of arrival times. A plan longer than
``max_steps`` is a failure, as in the step simulations.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from itertools import chain, islice
from typing import Any

import numpy as np

from .distance import UNREACHABLE, Distances
from .vocab import DEFAULT_MAPF_SOLVER, MAPF_SOLVERS, MapfSolver, check
from .world import Scenario, goal_label

Cell = tuple[int, int]

__all__ = ["DEFAULT_TIME_LIMIT", "MAPF_SOLVERS", "MapfPlan", "check_plan", "from_pymapf", "plan_paths", "to_pymapf"]
#: Default wall-clock budget of one MAPF solve, in seconds.
DEFAULT_TIME_LIMIT = 60.0
#: At most this many problems are listed by :func:`check_plan`.
MAX_PROBLEMS = 50


@dataclass
class MapfPlan:
    """Outcome of :func:`plan_paths`.

    ``paths[i]`` holds agent i's cell at t = 0..makespan (padded with its goal);
    ``arrivals[i]`` the time from which it stays on its goal (None if failed).
    On failure ``paths`` holds each agent's start only and ``error`` says why.
    """

    failed: bool
    makespan: int
    paths: list[list[Cell]]
    arrivals: list[int | None]
    sum_of_costs: int | None
    expanded: int = 0
    error: str | None = None
    solver: MapfSolver = DEFAULT_MAPF_SOLVER
    runtime: float = 0.0
    problems: list[str] = field(default_factory=list)


def to_pymapf(cell: Sequence[int], size: int) -> Cell:
    """Our ``(row, col)`` (row 0 at the bottom) -> pymapf ``(row, col)`` (row 0 at the top)."""
    return (size - 1 - int(cell[0]), int(cell[1]))


def from_pymapf(cell: Sequence[int], size: int) -> Cell:
    """Inverse of :func:`to_pymapf` (the map is its own inverse)."""
    return (size - 1 - int(cell[0]), int(cell[1]))


def _cell_text(c: Sequence[int]) -> str:
    return f"[{int(c[0])}, {int(c[1])}]"


def check_plan(
    scenario: Scenario, goals_per_agent: Sequence[int | Sequence[int]], paths: Sequence[Sequence[Sequence[int]]]
) -> list[str]:
    """Problems of a joint plan in our coordinates; an empty list means it is valid.

    ``goals_per_agent[i]`` is agent i's goal, as a goal index into
    ``scenario.goals`` or as a ``(row, col)`` cell. ``paths[i][t]`` is agent i's
    cell at timestep t; a shorter path means the agent waits on its last cell.
    Checked: one path per agent, each starting on the agent's start cell, every
    step a wait or a move to a 4-neighbour, never off the grid or onto an
    obstacle, ending on the agent's goal, no vertex conflict and no swap
    conflict at any timestep (including the padded tail).

    The rules run in that order and each stage returns before the next when it
    found something: a malformed plan is not checked for moves, and conflicts
    are looked for only in a plan whose every path is valid on its own. At most
    :data:`MAX_PROBLEMS` problems are listed.
    """
    shape = _plan_shape_problems(scenario, goals_per_agent, paths)
    if shape:
        return shape
    arrs, problems = _path_arrays(paths)
    if problems:
        return problems
    goals = _goal_cells(scenario, goals_per_agent)
    per_agent = chain.from_iterable(_path_problems(scenario, i, a, goals[i]) for i, a in enumerate(arrs))
    problems = list(islice(per_agent, MAX_PROBLEMS))
    if problems:
        return problems
    ids = _padded_cell_ids(arrs, scenario.size)
    conflicts = chain(_vertex_conflicts(ids, scenario.size), _swap_conflicts(ids, scenario.size))
    return list(islice(conflicts, MAX_PROBLEMS))


def _plan_shape_problems(
    scenario: Scenario, goals_per_agent: Sequence[int | Sequence[int]], paths: Sequence[Sequence[Sequence[int]]]
) -> list[str]:
    """The first of: not one path per agent, not one goal per agent, a goal index out of range."""
    k = scenario.k
    if len(paths) != k:
        return [f"the plan has {len(paths)} paths for {k} agents"]
    if len(goals_per_agent) != k:
        return [f"{len(goals_per_agent)} goals given for {k} agents"]
    for i, g in enumerate(goals_per_agent):
        if isinstance(g, int | np.integer) and not 0 <= int(g) < k:
            return [f"agent {i + 1}: no such goal index {int(g)}"]
    return []


def _goal_cells(scenario: Scenario, goals_per_agent: Sequence[int | Sequence[int]]) -> list[Cell]:
    """Each agent's goal as a cell: a goal index looked up in ``scenario.goals``, a cell as it is."""
    goals: list[Cell] = []
    for g in goals_per_agent:
        if isinstance(g, int | np.integer):
            goals.append((int(scenario.goals[int(g)][0]), int(scenario.goals[int(g)][1])))
        else:
            goals.append((int(g[0]), int(g[1])))
    return goals


def _path_arrays(paths: Sequence[Sequence[Sequence[int]]]) -> tuple[list[np.ndarray], list[str]]:
    """Each path as an int64 ``(T, 2)`` array with T >= 1, and one problem per path that is not one."""
    arrs: list[np.ndarray] = []
    problems: list[str] = []
    for i, p in enumerate(paths):
        try:
            a = np.asarray(p, dtype=np.int64)
        except (TypeError, ValueError):
            problems.append(f"agent {i + 1}: the path is not a list of [row, col] cells")
            continue
        if a.ndim != 2 or a.shape[1] != 2 or a.shape[0] == 0:
            problems.append(f"agent {i + 1}: the path is empty or not a list of [row, col] cells")
            continue
        arrs.append(a)
    return arrs, problems


def _path_problems(scenario: Scenario, i: int, a: np.ndarray, goal: Cell) -> Iterator[str]:
    """Agent i's path on its own: its start, the grid, the obstacles, its steps, its end (in that order)."""
    yield from _start_problems(i, a, scenario.agents[i])
    yield from _off_grid_problems(i, a, scenario.size)
    yield from _obstacle_problems(i, a, scenario.obstacles)
    yield from _jump_problems(i, a)
    yield from _end_problems(i, a, goal)


def _start_problems(i: int, a: np.ndarray, start: Sequence[int]) -> Iterator[str]:
    """The path must begin on the agent's start cell."""
    if a[0, 0] != start[0] or a[0, 1] != start[1]:
        yield f"agent {i + 1} starts at {_cell_text(a[0])}, not on its start {_cell_text(start)}"


def _inside(a: np.ndarray, n: int) -> np.ndarray:
    """Which cells of path ``a`` lie on the ``n`` x ``n`` grid."""
    return np.asarray((a[:, 0] >= 0) & (a[:, 0] < n) & (a[:, 1] >= 0) & (a[:, 1] < n))


def _off_grid_problems(i: int, a: np.ndarray, n: int) -> Iterator[str]:
    """The first three timesteps at which the path is off the grid."""
    for t in np.nonzero(~_inside(a, n))[0][:3]:
        yield f"agent {i + 1} is outside the {n}x{n} grid at {_cell_text(a[t])} at t={t}"


def _obstacle_problems(i: int, a: np.ndarray, obstacles: np.ndarray) -> Iterator[str]:
    """The first three timesteps at which the path stands on an obstacle (cells off the grid skipped)."""
    ok = np.nonzero(_inside(a, obstacles.shape[0]))[0]
    for t in ok[obstacles[a[ok, 0], a[ok, 1]]][:3]:
        yield f"agent {i + 1} is on an obstacle {_cell_text(a[t])} at t={t}"


def _jump_problems(i: int, a: np.ndarray) -> Iterator[str]:
    """The first three steps that are neither a wait nor a move to a 4-neighbour."""
    step = np.abs(np.diff(a, axis=0)).sum(axis=1)
    for t in np.nonzero(step > 1)[0][:3]:
        yield f"agent {i + 1} jumps from {_cell_text(a[t])} to {_cell_text(a[t + 1])} between t={t} and t={t + 1}"


def _end_problems(i: int, a: np.ndarray, goal: Cell) -> Iterator[str]:
    """The path must end on the agent's goal (where the agent then stays)."""
    if (int(a[-1, 0]), int(a[-1, 1])) != goal:
        yield f"agent {i + 1} ends at {_cell_text(a[-1])}, not on its goal {_cell_text(goal)}"


def _padded_cell_ids(arrs: Sequence[np.ndarray], n: int) -> np.ndarray:
    """The joint plan as cell ids ``row * n + col``, one row per agent, one column per timestep.

    Shorter paths are padded with their last cell up to the longest one.
    """
    horizon = max(a.shape[0] for a in arrs)
    ids = np.empty((len(arrs), horizon), dtype=np.int64)
    for i, a in enumerate(arrs):
        cid = a[:, 0] * n + a[:, 1]
        ids[i, : len(cid)] = cid
        ids[i, len(cid):] = cid[-1]
    return ids


def _vertex_conflicts(ids: np.ndarray, n: int) -> Iterator[str]:
    """Two agents on one cell at one timestep (from the cell ids sorted per timestep; each pair once)."""
    order = np.argsort(ids, axis=0, kind="stable")
    srt = np.take_along_axis(ids, order, axis=0)
    dup_r, dup_t = np.nonzero(srt[1:] == srt[:-1])
    for r, t in zip(dup_r.tolist(), dup_t.tolist(), strict=True):
        i, j = sorted((int(order[r, t]), int(order[r + 1, t])))
        cell = divmod(int(ids[i, t]), n)
        yield f"agents {i + 1} and {j + 1} are both at {_cell_text(cell)} at t={t} (vertex conflict)"


def _swap_conflicts(ids: np.ndarray, n: int) -> Iterator[str]:
    """Two agents trading cells in one step (each pair once per step)."""
    horizon = ids.shape[1]
    if horizon <= 1:
        return
    a_, b_ = ids[:, :-1], ids[:, 1:]
    moving = a_ != b_
    cells = np.int64(n * n)
    ts = np.broadcast_to(np.arange(horizon - 1, dtype=np.int64), a_.shape)
    fwd = (ts * cells + a_) * cells + b_
    rev = (ts * cells + b_) * cells + a_
    hit = moving & np.isin(rev, fwd[moving])
    seen: set[tuple[int, int, int]] = set()
    for i, t in zip(*np.nonzero(hit), strict=True):
        i, t = int(i), int(t)
        j = int(np.nonzero((ids[:, t] == ids[i, t + 1]) & (ids[:, t + 1] == ids[i, t]))[0][0])
        key = (min(i, j), max(i, j), t)
        if key in seen:
            continue
        seen.add(key)
        ci, cj = divmod(int(ids[i, t]), n), divmod(int(ids[j, t]), n)
        yield (f"agents {key[0] + 1} and {key[1] + 1} swap {_cell_text(ci)} <-> {_cell_text(cj)} "
               f"between t={t} and t={t + 1} (swap conflict)")


# -- fast distances for pymapf's PIBT / LaCAM ---------------------------------------------

class _FieldOracle:
    """pymapf distance-oracle interface over our BFS fields (pymapf coordinates)."""

    def __init__(self, fields: dict[str, np.ndarray]) -> None:
        self._fields = fields

    def __call__(self, name: str, cell: Cell) -> float:
        d = int(self._fields[name][cell])
        return float("inf") if d == UNREACHABLE else float(d)

    def reachable(self, name: str, cell: Cell) -> bool:
        return int(self._fields[name][cell]) != UNREACHABLE


_PATCH_LOCK = threading.Lock()

#: The factory pymapf's PIBT and LaCAM call for their distance tables: ``(grid, goals_by_name, allow_diagonals)``.
_OracleFactory = Callable[..., Any]


@contextmanager
def _replace_pymapf_distance_oracle(make: Callable[[_OracleFactory], _OracleFactory]) -> Iterator[bool]:
    """While the block runs, pymapf's PIBT and LaCAM build their distance tables with ``make(original)``.

    The one place where we touch a private name of pymapf, on purpose: pymapf 0.9's
    ``PIBT`` and ``LaCAM`` take no public argument for a distance oracle or for
    precomputed tables; both build one backward Dijkstra table per agent (pure
    Python, the bulk of their time at hundreds of agents on 256x256) by calling the
    module attribute ``_DistanceOracle`` of ``pymapf.algorithms.pibt``, which
    ``pymapf.algorithms.lacam`` imports under the same name. Replacing that attribute
    in both modules is the only way to give them our BFS fields. If the attribute
    is missing or the two modules disagree (a pymapf we do not know), nothing is
    replaced and pymapf's own tables are used. Yields whether the replacement is in
    place; one solve at a time holds it, and the original is always restored.
    """
    try:
        import pymapf.algorithms.lacam as lacam_mod
        import pymapf.algorithms.pibt as pibt_mod
    except ImportError:  # pragma: no cover - layout of another pymapf version
        yield False
        return
    original = getattr(pibt_mod, "_DistanceOracle", None)
    if original is None or getattr(lacam_mod, "_DistanceOracle", None) is not original:
        yield False  # pragma: no cover - not the pymapf we know: use its own oracle
        return
    assert original is not None
    factory = make(original)
    with _PATCH_LOCK:
        pibt_mod._DistanceOracle = factory
        lacam_mod._DistanceOracle = factory
        try:
            yield True
        finally:
            pibt_mod._DistanceOracle = original
            lacam_mod._DistanceOracle = original


def _field_oracle_factory(fields: dict[str, np.ndarray], goals: dict[str, Cell],
                          fallback: _OracleFactory) -> _OracleFactory:
    """pymapf's oracle factory with our fields for exactly ``goals`` (4-neighbour moves), else ``fallback``."""

    def factory(grid: Any, goals_by_name: dict[str, Cell], allow_diagonals: bool = False) -> Any:
        if allow_diagonals or dict(goals_by_name) != goals:
            return fallback(grid, goals_by_name, allow_diagonals)
        return _FieldOracle(fields)

    return factory


@contextmanager
def _fast_distances(fields: dict[str, np.ndarray], goals: dict[str, Cell]) -> Iterator[None]:
    """pymapf's PIBT / LaCAM read goal distances from ``fields`` (pymapf coordinates, keyed by agent name)."""
    with _replace_pymapf_distance_oracle(lambda original: _field_oracle_factory(fields, goals, original)):
        yield


# -- plan_paths and its phases ---------------------------------------------------------------

class _Timeout(Exception):
    pass


def _failed(scenario: Scenario, solver: MapfSolver, error: str, max_steps: int, runtime: float = 0.0,
            expanded: int = 0, problems: list[str] | None = None) -> MapfPlan:
    """A failed plan: every agent on its start, no arrivals, ``error`` says why."""
    starts = [[(int(r), int(c))] for r, c in scenario.agents]
    return MapfPlan(True, max_steps, starts, [None] * scenario.k, None, expanded, error, solver, runtime,
                    problems or [])


@dataclass(frozen=True)
class _Instance:
    """A pymapf instance of one assignment, with the goal fields its PIBT / LaCAM read instead of Dijkstra."""

    problem: Any  # pymapf.MAPFProblem
    names: list[str]  # agent i is names[i] = "a{i + 1}"
    goal_cells: dict[str, Cell]  # pymapf coordinates
    fields: dict[str, np.ndarray]  # each agent's goal field, flipped to pymapf's rows


def _target_error(scenario: Scenario, targets: Sequence[int]) -> str | None:
    """Why the targets are not an assignment (a goal index out of range, two agents on one goal), or None."""
    k = scenario.k
    for i, g in enumerate(targets):
        if not 0 <= g < k:
            return f"agent {i + 1} has no target"
    if len(set(targets)) != k:
        return "two agents share a target"
    return None


def _unreachable_error(dist: Distances, targets: Sequence[int]) -> str | None:
    """The first agent that cannot reach its target, as an error, or None."""
    for i, g in enumerate(targets):
        if dist.matrix[i, g] == UNREACHABLE:
            return f"agent {i + 1} cannot reach goal {goal_label(g)}"
    return None


def _build_instance(scenario: Scenario, targets: Sequence[int], dist: Distances) -> _Instance:
    """The pymapf problem (its row 0 is our top row) and the goal fields in its coordinates."""
    import pymapf

    k, n = scenario.k, scenario.size
    grid = pymapf.GridMap(scenario.obstacles[::-1, :])  # pymapf row 0 = our top row
    names = [f"a{i + 1}" for i in range(k)]
    goal_cells = {names[i]: to_pymapf(scenario.goals[g], n) for i, g in enumerate(targets)}
    agents = [pymapf.Agent(names[i], to_pymapf(scenario.agents[i], n), goal_cells[names[i]]) for i in range(k)]
    fields = {names[i]: dist.fields[g][::-1, :] for i, g in enumerate(targets)}
    return _Instance(pymapf.MAPFProblem(grid, agents), names, goal_cells, fields)


def _make_solver(solver: MapfSolver, *, max_steps: int, time_limit: float, seed: int,
                 started: float) -> tuple[Any, Callable[[Any], None] | None]:
    """pymapf's solver with our limits, and the observer that enforces prioritized planning's deadline."""
    import pymapf

    if solver == "lacam":
        return pymapf.get_solver("lacam", time_limit=time_limit, seed=seed, max_expansions=200_000), None
    if solver == "pibt":
        return pymapf.get_solver("pibt", max_timestep=max_steps, seed=seed, time_limit=time_limit), None
    if solver == "cbs":
        return pymapf.get_solver("cbs", time_limit=time_limit, max_expansions=100_000), None

    def _deadline(event: Any) -> None:  # prioritized planning has no time limit of its own
        if time.perf_counter() - started > time_limit:
            raise _Timeout

    return pymapf.get_solver("prioritized"), _deadline


def _no_plan_reason(solver: MapfSolver, runtime: float, *, max_steps: int, time_limit: float) -> str:
    """Why a solver that returned no solution found none (the end of "{solver} found no plan ...")."""
    if runtime >= time_limit:
        return f"within {time_limit:g} s"
    if solver == "lacam":
        return "within its 200000 expansions (LaCAM is complete only without limits)"
    if solver == "pibt":
        return f"within {max_steps} steps (PIBT is incomplete: a livelock or a dead end)"
    if solver == "prioritized":
        return "(prioritized planning is incomplete: a lower-priority agent is blocked)"
    return "within its limits"


def _arrivals(scenario: Scenario, targets: Sequence[int], paths: Sequence[Sequence[Cell]]) -> list[int | None]:
    """Each agent's arrival: the time from which it stays on its goal."""
    arrivals: list[int | None] = []
    for i, p in enumerate(paths):
        goal = (int(scenario.goals[targets[i]][0]), int(scenario.goals[targets[i]][1]))
        t = len(p) - 1
        while t > 0 and p[t - 1] == goal:
            t -= 1
        arrivals.append(t)
    return arrivals


def _plan_of_solution(scenario: Scenario, targets: Sequence[int], names: Sequence[str], solution: Any, *,
                      solver: MapfSolver, max_steps: int, runtime: float) -> MapfPlan:
    """A pymapf solution in our coordinates, checked by :func:`check_plan`, padded to its makespan."""
    n = scenario.size
    raw: list[list[Cell]] = []
    for name in names:
        p = solution.paths.get(name)
        raw.append([from_pymapf(c, n) for c in p] if p else [])
    expanded = int(solution.expansions)
    problems = check_plan(scenario, targets, raw)
    if problems:
        more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
        return _failed(scenario, solver, f"invalid plan from {solver}: {problems[0]}{more}", max_steps,
                       runtime, expanded, problems)
    arrivals = _arrivals(scenario, targets, raw)
    makespan = max((a for a in arrivals if a is not None), default=0)
    if makespan > max_steps:
        return _failed(scenario, solver, f"the {solver} plan takes {makespan} steps, more than max_steps "
                       f"{max_steps}", max_steps, runtime, expanded)
    paths = [(p + [p[-1]] * (makespan + 1 - len(p)))[: makespan + 1] for p in raw]
    soc = int(sum(a for a in arrivals if a is not None))
    return MapfPlan(False, makespan, paths, arrivals, soc, expanded, None, solver, runtime)


def _solve(scenario: Scenario, targets: Sequence[int], inst: _Instance, *, solver: MapfSolver, max_steps: int,
           time_limit: float, seed: int) -> MapfPlan:
    """Run the solver on the instance (our fields as PIBT / LaCAM distances); its failures become plans."""
    started = time.perf_counter()
    algo, observer = _make_solver(solver, max_steps=max_steps, time_limit=time_limit, seed=seed, started=started)
    try:
        with _fast_distances(inst.fields, inst.goal_cells):
            solution = algo.solve(inst.problem, observer=observer)
    except _Timeout:
        return _failed(scenario, solver, f"{solver} found no plan within {time_limit:g} s", max_steps,
                       time.perf_counter() - started)
    except (MemoryError, RecursionError) as exc:
        return _failed(scenario, solver, f"{solver} gave up: {type(exc).__name__}", max_steps,
                       time.perf_counter() - started)
    runtime = time.perf_counter() - started
    if solution is None:
        why = _no_plan_reason(solver, runtime, max_steps=max_steps, time_limit=time_limit)
        return _failed(scenario, solver, f"{solver} found no plan {why}", max_steps, runtime)
    return _plan_of_solution(scenario, targets, inst.names, solution, solver=solver, max_steps=max_steps,
                             runtime=runtime)


def plan_paths(
    scenario: Scenario,
    targets: Sequence[int],
    dist: Distances | None = None,
    *,
    solver: MapfSolver = DEFAULT_MAPF_SOLVER,
    max_steps: int = 100,
    time_limit: float = DEFAULT_TIME_LIMIT,
    seed: int = 0,
) -> MapfPlan:
    """Conflict-free paths taking agent i to goal ``targets[i]``, validated by :func:`check_plan`.

    Never raises for a solver failure: a missing target, an unreachable goal, a
    solver that finds nothing (or times out), an invalid plan or one longer
    than ``max_steps`` all give ``failed=True`` with ``error`` set.
    """
    check(solver, MAPF_SOLVERS, "MAPF solver")
    targets = [int(g) for g in targets]
    if len(targets) != scenario.k:
        raise ValueError(f"{len(targets)} targets for {scenario.k} agents")
    error = _target_error(scenario, targets)
    if error is None:
        dist = dist if dist is not None else Distances(scenario)
        error = _unreachable_error(dist, targets)
    if error is not None:
        return _failed(scenario, solver, error, max_steps)
    assert dist is not None
    inst = _build_instance(scenario, targets, dist)
    return _solve(scenario, targets, inst, solver=solver, max_steps=max_steps, time_limit=time_limit, seed=seed)
