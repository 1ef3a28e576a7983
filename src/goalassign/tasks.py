"""Task lists of lifelong problems: each task an ordered list of errand cells, and the size of the revealed pool.

A lifelong problem (a League of Robot Runners problem, :mod:`goalassign.lorr`)
is a world, a team of agents and a list of tasks. A task is finished when one
agent visits its errands in order; ``task_pool`` tasks are revealed at any time,
and when ``j`` of them finish the next ``j`` of the list, in list order, are
revealed. Tasks may share cells, and a cell may be an errand any number of times
(unlike a goal of the one-shot problem, which holds a cell alone).

The scenario format carries a task list in ``meta``, under the key
:data:`META_KEY`, with a fixed schema that :func:`task_set` checks::

    meta:
      lifelong:
        task_pool: 60                              # tasks revealed at any time (>= 1)
        tasks: [[[3, 4], [20, 7]], [[5, 5], ...]]  # each task: its errands, [row, col], in order
        notes: "not modelled: ..."                 # optional: one line of what the source said that we ignore

``meta`` is the scenario format's place for data the world itself does not
need (:mod:`goalassign.world`): a one-shot episode ignores it, a lifelong one
reads it through :func:`task_set`, and :func:`~goalassign.world.save_scenario`
and :func:`~goalassign.world.load_scenario` round-trip it unchanged. Every
errand must be a free cell inside the grid.

In memory the tasks are a :class:`TaskSet`: the errands of all tasks in one
``(E, 2)`` array and each task's slice of it in ``offsets`` (task ``i`` is
``cells[offsets[i]:offsets[i + 1]]``), the shape a compiled loop reads.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .errors import InputError
from .fileio import short

if TYPE_CHECKING:
    from .world import Scenario

#: The ``meta`` key of a scenario's task list.
META_KEY = "lifelong"
#: Most tasks a task list may hold.
MAX_TASKS = 1_000_000
#: Most errands one task may have.
MAX_ERRANDS = 1_000


@dataclass(frozen=True, eq=False)
class TaskSet:
    """A lifelong problem's tasks, in list order, and how many are revealed at once.

    ``cells``: ``(E, 2)`` int64 ``[row, col]`` errands of all tasks, task after task;
    ``offsets``: ``(m + 1,)`` int64, task ``i``'s errands are ``cells[offsets[i]:offsets[i + 1]]``;
    ``pool``: the number of revealed tasks (``task_pool``); ``notes``: one line, or ``""``.
    """

    cells: np.ndarray
    offsets: np.ndarray
    pool: int
    notes: str = ""

    @classmethod
    def from_tasks(cls, tasks: Any, pool: int, notes: str = "") -> TaskSet:
        """A task set from a sequence of tasks, each a sequence of ``(row, col)`` errands (not validated)."""
        lengths = [len(t) for t in tasks]
        offsets = np.zeros(len(lengths) + 1, dtype=np.int64)
        np.cumsum(lengths, out=offsets[1:])
        flat = list(itertools.chain.from_iterable(tasks))
        cells = np.asarray(flat, dtype=np.int64).reshape(-1, 2)
        return cls(cells, offsets, int(pool), notes)

    @property
    def count(self) -> int:
        """Number of tasks ``m``."""
        return int(self.offsets.shape[0] - 1)

    def task(self, i: int) -> np.ndarray:
        """The ``(n_i, 2)`` errands of task ``i`` (0-based), in visiting order."""
        return self.cells[self.offsets[i] : self.offsets[i + 1]]

    def tasks(self) -> list[list[tuple[int, int]]]:
        """Every task as a list of ``(row, col)`` errands."""
        flat = [(int(r), int(c)) for r, c in self.cells.tolist()]
        bounds = self.offsets.tolist()
        return [flat[a:b] for a, b in itertools.pairwise(bounds)]

    def to_meta(self) -> dict[str, Any]:
        """The ``meta[META_KEY]`` form (plain lists and ints)."""
        out: dict[str, Any] = {"task_pool": self.pool, "tasks": [[list(c) for c in t] for t in self.tasks()]}
        if self.notes:
            out["notes"] = self.notes
        return out

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, TaskSet):
            return NotImplemented
        return (self.pool == other.pool and self.notes == other.notes
                and np.array_equal(self.offsets, other.offsets) and np.array_equal(self.cells, other.cells))

    __hash__ = None  # type: ignore[assignment]


def _error(message: str, source: str | Path | None) -> InputError:
    from .world import ScenarioError

    return ScenarioError(f"meta.{META_KEY}: {message}", source)


def task_set(scenario: Scenario, source: str | Path | None = None) -> TaskSet | None:
    """The scenario's task list (``meta[META_KEY]``), checked against its grid; None when it has none.

    Raises :class:`~goalassign.world.ScenarioError` (one line, naming ``source``)
    on the first problem: unknown keys, a ``task_pool`` that is not an integer
    >= 1, an empty list, an empty task, an errand that is not a ``[row, col]``
    pair of integers inside the grid, or one on an obstacle.
    """
    raw = scenario.meta.get(META_KEY)
    if raw is None:
        return None
    if not isinstance(raw, dict):
        raise _error(f"must be a mapping with task_pool and tasks, got {short(raw)}", source)
    unknown = set(raw) - {"task_pool", "tasks", "notes"}
    if unknown:
        raise _error(f"unknown key(s) {short(sorted(map(str, unknown)))}; expected task_pool, tasks, notes", source)
    pool, tasks, notes = raw.get("task_pool"), raw.get("tasks"), raw.get("notes", "")
    if isinstance(pool, bool) or not isinstance(pool, int) or pool < 1:
        raise _error(f"task_pool must be an integer >= 1, got {short(pool)}", source)
    if not isinstance(notes, str) or "\n" in notes:
        raise _error(f"notes must be one line of text, got {short(notes)}", source)
    if not isinstance(tasks, list) or not tasks:
        raise _error(f"tasks must be a non-empty list of tasks, got {short(tasks)}", source)
    if len(tasks) > MAX_TASKS:
        raise _error(f"{len(tasks)} tasks exceeds the limit of {MAX_TASKS}", source)
    for i, t in enumerate(tasks):
        if not isinstance(t, list) or not t or len(t) > MAX_ERRANDS:
            raise _error(f"tasks[{i}] must be a list of 1..{MAX_ERRANDS} [row, col] errands, got {short(t)}", source)
    flat = list(itertools.chain.from_iterable(tasks))
    if set(map(type, flat)) != {list} or set(map(len, flat)) != {2} or set(
            map(type, itertools.chain.from_iterable(flat))) != {int}:
        bad = next(i for i, t in enumerate(tasks) for c in t
                   if not isinstance(c, list) or len(c) != 2 or {type(v) for v in c} != {int})
        raise _error(f"tasks[{bad}] has an errand that is not a [row, col] pair of integers: {short(tasks[bad])}",
                     source)
    out = TaskSet.from_tasks(tasks, pool, notes)
    _check_cells(out, scenario, source)
    return out


def _check_cells(ts: TaskSet, scenario: Scenario, source: str | Path | None) -> None:
    """Every errand inside the grid and free; the first bad one (by task) raises."""
    n = scenario.size
    rc = ts.cells
    outside = ~((rc >= 0) & (rc < n)).all(axis=1)
    blocked = np.zeros(len(rc), dtype=bool)
    inside = ~outside
    blocked[inside] = scenario.obstacles[rc[inside, 0], rc[inside, 1]]
    for bad, problem in ((outside, f"is outside the {n}x{n} grid"), (blocked, "is an obstacle")):
        if bad.any():
            j = int(np.flatnonzero(bad)[0])
            i = int(np.searchsorted(ts.offsets, j, side="right") - 1)
            raise _error(f"tasks[{i}] errand {j - int(ts.offsets[i]) + 1} {rc[j].tolist()} {problem}", source)


def with_tasks(scenario: Scenario, tasks: TaskSet) -> Scenario:
    """The scenario with ``tasks`` as its task list (``meta[META_KEY]``), other meta kept."""
    from dataclasses import replace

    return replace(scenario, meta={**scenario.meta, META_KEY: tasks.to_meta()})
