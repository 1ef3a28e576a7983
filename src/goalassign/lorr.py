"""League of Robot Runners (LoRR) problems as scenarios with a task list.

A LoRR problem is a JSON file naming a map, an agents file and a tasks file,
by paths relative to itself::

    {"mapFile": "maps/maze-32-32-2.map", "agentFile": "agents/maze-example_40.agents",
     "taskFile": "tasks/maze-example_40.tasks", "teamSize": 40, "numTasksReveal": 1.5,
     "agentCounter": 3, "agentSize": 1.0, "delayConfig": {...}}

* The map is MovingAI's ``.map`` format (:mod:`goalassign.movingai`), with the
  LoRR characters ``E`` (emitter) and ``S`` (service point) free besides ``.``;
  ``@`` and ``T`` are obstacles.
* A location is one integer ``row * width + col`` with row 0 the map file's
  **first** line (the top). Our cells are ``[row, col]`` with row 0 at the
  **bottom**: :func:`to_cell` gives ``(height - 1 - loc // width, loc % width)``
  and :func:`to_location` is its inverse.
* The agents file: an optional ``#`` comment line, the count ``n``, then ``n``
  locations, one a line. The first ``teamSize`` are the team (the room example
  lists 250 agents for a team of 150).
* The tasks file: an optional ``#`` line, the count ``m``, then ``m`` lines, each
  the comma-separated locations of a task's errands, visited in that order.
* ``task_pool`` is ``numTasksReveal * teamSize`` rounded down (in floating point,
  as the start kit computes it; ``numTasksReveal`` is 1 when absent).

Our grids are square. A ``H x W`` map becomes an ``N x N`` grid with
``N = max(H, W)``, padded with obstacles above the map's top line (rows
``H .. N-1``) and right of its last column, as :func:`goalassign.movingai.load_movingai`
does: the map keeps its coordinates and nobody walks into the padding (the
warehouse map, 140 x 500, is a 500 x 500 grid whose top 360 rows are walls).

The scenario's ``goals`` are a one-shot reading of the problem for the paper's
rules (the ``k`` goals of a ``k``-agent world): the first errand of each task
in file order, skipping a cell that is an agent's start or an earlier goal,
until there are ``teamSize`` of them (then the later errands, if the first ones
run out). The lifelong problem itself is the task list, carried in ``meta``
(:mod:`goalassign.tasks`), with the map's size and the problem's file names.

The 2026 rules we do not model (``agentCounter``: an action takes that many
ticks, here one step; ``agentSize``: a robot's footprint, here one cell;
``delayConfig``: random delays, here none), and any other key of the problem
file we do not read, are listed in one line of the task list's ``notes``, never
silently ignored (``docs/beyond.md`` has them in a table).

Every problem raises :class:`~goalassign.world.ScenarioError`, one line naming
the file it is in (the problem, the map, the agents or the tasks file).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .fileio import read_data, read_text, short
from .movingai import FREE_CHARS, padding_rects, parse_map
from .tasks import TaskSet, with_tasks
from .world import MAX_AGENTS, Scenario, ScenarioError

#: Passable map characters of LoRR maps: MovingAI's, and emitters (``E``) and service points (``S``).
LORR_FREE_CHARS = FREE_CHARS | {"E", "S"}
#: The problem-file keys that name its parts; a JSON file with all three is taken for a LoRR problem.
FILE_KEYS = ("mapFile", "agentFile", "taskFile")
#: Largest file :func:`is_lorr_problem` reads to decide (a problem file is a few hundred bytes).
MAX_PROBLEM_BYTES = 1 << 20
#: Keys of the 2026 rules we read but do not model, with what they mean.
UNMODELLED = {"agentCounter": "ticks per action", "agentSize": "robot footprint", "delayConfig": "random delays"}
#: Keys read and modelled (or informational: ``version``).
_READ = frozenset({*FILE_KEYS, "teamSize", "numTasksReveal", "version"})


@dataclass(frozen=True)
class LorrProblem:
    """A problem file's fields, its parts resolved against its folder."""

    path: Path
    map_file: Path
    agent_file: Path
    task_file: Path
    team_size: int
    reveal: float
    #: Keys of the file we do not model, with their values (for the notes).
    ignored: dict[str, Any] = field(default_factory=dict)

    def task_pool(self, team_size: int | None = None) -> int:
        """``numTasksReveal * teamSize`` rounded down (``team_size`` overrides the file's)."""
        return math.floor(self.reveal * (self.team_size if team_size is None else team_size))


def to_cell(loc: int, height: int, width: int) -> tuple[int, int]:
    """LoRR location (row 0 at the top) -> our ``(row, col)`` (row 0 at the bottom)."""
    lrow, col = divmod(int(loc), width)
    return height - 1 - lrow, col


def to_location(row: int, col: int, height: int, width: int) -> int:
    """Our ``(row, col)`` -> LoRR location; inverse of :func:`to_cell`."""
    return (height - 1 - int(row)) * width + int(col)


def is_lorr_problem(path: str | Path) -> bool:
    """Whether ``path`` is a ``.json`` file holding a mapping with mapFile, agentFile and taskFile."""
    p = Path(path)
    if p.suffix.lower() != ".json" or not p.is_file() or p.stat().st_size > MAX_PROBLEM_BYTES:
        return False  # a big .json is a scenario: not read twice to find out
    try:
        data = read_data(p, ScenarioError)
    except ScenarioError:
        return False
    return isinstance(data, dict) and all(k in data for k in FILE_KEYS)


def read_problem(path: str | Path) -> LorrProblem:
    """The fields of a LoRR problem file, checked (raises :class:`ScenarioError` naming it)."""
    p = Path(path)
    data = read_data(p, ScenarioError)
    if not isinstance(data, dict):
        raise ScenarioError("not a LoRR problem: expected a JSON object with mapFile, agentFile, taskFile", p)
    parts = []
    for key in FILE_KEYS:
        value = data.get(key)
        if not isinstance(value, str) or not value:
            raise ScenarioError(f"'{key}' must be a file path (a string), got {short(value)}", p)
        parts.append(p.parent / value)
    team = data.get("teamSize")
    if isinstance(team, bool) or not isinstance(team, int) or not 1 <= team <= MAX_AGENTS:
        raise ScenarioError(f"'teamSize' must be an integer between 1 and {MAX_AGENTS}, got {short(team)}", p)
    reveal = data.get("numTasksReveal", 1)
    if isinstance(reveal, bool) or not isinstance(reveal, int | float) or not 0 < reveal <= 1000:
        raise ScenarioError(f"'numTasksReveal' must be a number above 0 (at most 1000), got {short(reveal)}", p)
    if math.floor(reveal * team) < 1:
        raise ScenarioError(f"numTasksReveal {reveal} x teamSize {team} reveals no task (rounded down to 0)", p)
    ignored = {k: v for k, v in data.items() if k not in _READ}
    return LorrProblem(p, parts[0], parts[1], parts[2], team, float(reveal), ignored)


def _numbered_lines(path: Path) -> tuple[int, list[tuple[int, str]]]:
    """The declared count and the data lines ``(line number, text)`` of an agents or tasks file."""
    lines = [(i, ln.strip()) for i, ln in enumerate(read_text(path, ScenarioError).splitlines(), start=1)]
    lines = [(i, ln) for i, ln in lines if ln]
    if lines and lines[0][1].startswith("#"):
        lines = lines[1:]
    if not lines:
        raise ScenarioError("empty: expected a count line, then one entry a line", path)
    n0, head = lines[0]
    try:
        count = int(head)
    except ValueError:
        raise ScenarioError(f"line {n0}: expected the count (an integer), got {short(head)}", path) from None
    rest = lines[1:]
    if count < 0 or count != len(rest):
        raise ScenarioError(f"line {n0}: the count says {count}, the file has {len(rest)} entries", path)
    return count, rest


def _locations(text: str, lineno: int, path: Path, cells: int, blocked: np.ndarray) -> list[int]:
    """The comma-separated locations of one line, each inside the map and free."""
    try:
        locs = [int(x) for x in text.split(",")]
    except ValueError:
        raise ScenarioError(f"line {lineno}: expected comma-separated locations, got {short(text)}", path) from None
    for loc in locs:
        if not 0 <= loc < cells:
            raise ScenarioError(f"line {lineno}: location {loc} is outside the map (0..{cells - 1})", path)
        if blocked[loc]:
            raise ScenarioError(f"line {lineno}: location {loc} is an obstacle of the map", path)
    return locs


def read_agents(path: Path, team: int, blocked: np.ndarray) -> list[int]:
    """The first ``team`` start locations (distinct, free) of an agents file; ``blocked``: the flat map."""
    count, lines = _numbered_lines(path)
    if count < team:
        raise ScenarioError(f"the team has {team} agents but the file lists {count}", path)
    starts: list[int] = []
    seen: dict[int, int] = {}
    for lineno, text in lines[:team]:
        locs = _locations(text, lineno, path, blocked.size, blocked)
        if len(locs) != 1:
            raise ScenarioError(f"line {lineno}: expected one location, got {short(text)}", path)
        if locs[0] in seen:
            raise ScenarioError(f"line {lineno}: location {locs[0]} is also the start on line {seen[locs[0]]}", path)
        seen[locs[0]] = lineno
        starts.append(locs[0])
    return starts


def read_tasks(path: Path, blocked: np.ndarray) -> list[list[int]]:
    """Every task of a tasks file, as its errand locations in order (each inside the map, free)."""
    count, lines = _numbered_lines(path)
    if count == 0:
        raise ScenarioError("the file has no tasks", path)
    return [_locations(text, lineno, path, blocked.size, blocked) for lineno, text in lines]


def one_shot_goals(tasks: list[list[int]], starts: list[int], k: int, source: Path) -> list[int]:
    """The one-shot goals: first errands in task order, then later ones, skipping taken cells (module docstring)."""
    taken = set(starts)
    goals: list[int] = []
    depth = max(len(t) for t in tasks)
    for j in range(depth):
        for t in tasks:
            if j < len(t) and t[j] not in taken:
                taken.add(t[j])
                goals.append(t[j])
                if len(goals) == k:
                    return goals
    raise ScenarioError(f"the tasks have {len(goals)} errand cells apart from the agents' starts; the one-shot "
                        f"world of {k} agents needs {k} goals", source)


def notes_line(problem: LorrProblem) -> str:
    """The one line of what the problem says that we do not model or read."""
    parts = []
    for key, value in problem.ignored.items():
        what = UNMODELLED.get(key, "not read")
        if isinstance(value, dict):
            inner = ", ".join(f"{k}={v}" for k, v in value.items() if not isinstance(v, dict | list))
            parts.append(f"{key} ({what}: {inner})")
        else:
            parts.append(f"{key}={value} ({what})")
    return ("not modelled: " + "; ".join(parts)) if parts else ""


def load_lorr(path: str | Path, team_size: int | None = None) -> Scenario:
    """The scenario of a LoRR problem file, with its task list in ``meta`` (module docstring).

    ``team_size`` replaces the file's ``teamSize`` (the first ``team_size`` agents;
    the pool is ``numTasksReveal * team_size`` rounded down).
    """
    problem = read_problem(path)
    team = problem.team_size if team_size is None else int(team_size)
    if not 1 <= team <= MAX_AGENTS:
        raise ScenarioError(f"the team size must be between 1 and {MAX_AGENTS}, got {team}", problem.path)
    pool = problem.task_pool(team)
    if pool < 1:
        raise ScenarioError(f"numTasksReveal {problem.reveal} x team {team} reveals no task", problem.path)
    m = parse_map(problem.map_file, LORR_FREE_CHARS)
    flat = m.blocked.ravel()
    starts = read_agents(problem.agent_file, team, flat)
    locs = read_tasks(problem.task_file, flat)
    goals = one_shot_goals(locs, starts, team, problem.task_file)
    h, w = m.height, m.width
    n = max(h, w)

    def cells(values: list[int]) -> np.ndarray:
        lrow, col = np.divmod(np.asarray(values, dtype=np.int64), w)
        return np.stack([h - 1 - lrow, col], axis=1).reshape(-1, 2)

    mask = np.ones((n, n), dtype=bool)
    mask[:h, :w] = m.blocked[::-1, :]  # our row r is the map's line h-1-r
    tasks = TaskSet.from_tasks([[to_cell(x, h, w) for x in t] for t in locs], pool, notes_line(problem))
    meta = {"lorr": problem.path.name, "map": problem.map_file.name, "map_height": h, "map_width": w}
    # Built directly: every location was checked above (inside the map, free, starts and goals distinct).
    sc = Scenario(n, cells(starts), cells(goals), mask, name=f"{problem.path.stem}-{team}", meta=meta,
                  obstacle_rects=padding_rects(h, w))
    return with_tasks(sc, tasks)
