"""Grid worlds and scenarios: the data everything else reads.

A cell is ``(row, col)`` with row 0 at the **bottom** and col 0 at the left;
"up" is row+1.  Agents are numbered 1..k in file order (that order is their
priority), goals are lettered A, B, ... in file order (``goal_label``).

Scenario files are YAML (the reference format) or JSON with the same keys::

    size: 20
    agents: [[3, 1], [3, 5]]
    goals: [[1, 4], [0, 6]]
    obstacles: [[3, 3], [4, 4]]

Optional keys: ``name`` (a string), ``meta`` (a mapping of anything YAML can
hold; dates become ISO strings) and ``obstacle_rects``, a list of inclusive
rectangles ``[row0, col0, row1, col1]`` that are obstacles as a whole (a
MovingAI map's padding is two of them instead of millions of cells),
``obstacle_mask``, the compact form of a big grid's obstacles (one base64 string
per row, :mod:`goalassign.gridmask`; :func:`save_scenario` writes it for grids
above 64x64 when it is the smaller text), and
``events``, changes of the world during an episode (``{t: 5, add_goal: [r, c]}``,
``block``, ``unblock``, ``remove_agent``: :mod:`goalassign.events`).

Everything loaded is validated, with strict types (``obstacles: false`` is an
error, not "no obstacles"; ``true`` is not the integer 1); a problem raises
:class:`ScenarioError`, whose message is one line naming the file and the problem.
The error and the limits (:data:`MAX_SIZE`, :data:`MAX_AGENTS`, :data:`MAX_RECTS`) are
defined in :mod:`goalassign.worldlimits`, below this module and the events, and are
imported from here.
"""

from __future__ import annotations

import itertools
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import yaml

from .fileio import clip, read_data, short, write_atomic
from .worldlimits import MAX_AGENTS, MAX_RECTS, MAX_SIZE, ScenarioError

if TYPE_CHECKING:
    from .events import Event


#: (drow, dcol) of the four moves in the reference tie order: up, down, left, right.
MOVES: tuple[tuple[int, int], ...] = ((1, 0), (-1, 0), (0, -1), (0, 1))
MOVE_NAMES: tuple[str, ...] = ("up", "down", "left", "right")


def goal_label(index: int) -> str:
    """Letter(s) of goal ``index`` (0-based): A..Z, then AA, AB, ... like spreadsheet columns."""
    if index < 0:
        raise ValueError("goal index must be >= 0")
    label = ""
    n = index + 1
    while n:
        n, rem = divmod(n - 1, 26)
        label = chr(ord("A") + rem) + label
    return label


def goal_index(label: str) -> int:
    """Inverse of :func:`goal_label` (case-insensitive). Raises ValueError on a non-label."""
    text = label.strip().upper()
    if not text or not text.isascii() or not text.isalpha():
        raise ValueError(f"not a goal label: {label!r}")
    n = 0
    for ch in text:
        n = n * 26 + (ord(ch) - ord("A") + 1)
    return n - 1


@dataclass(frozen=True, eq=False)
class Scenario:
    """A world (side ``size``, obstacle mask) with k agents and k goals.

    ``agents`` and ``goals`` are ``(k, 2)`` int arrays of ``(row, col)``;
    ``obstacles`` is a ``(size, size)`` bool array indexed ``[row, col]``.
    Build one with :meth:`from_cells` (validates) rather than directly.
    """

    size: int
    agents: np.ndarray
    goals: np.ndarray
    obstacles: np.ndarray
    name: str = ""
    meta: dict[str, Any] = field(default_factory=dict)
    #: Inclusive ``(row0, col0, row1, col1)`` rectangles of ``obstacles`` written as rectangles, not cells.
    obstacle_rects: tuple[tuple[int, int, int, int], ...] = ()
    #: Changes of the world during an episode, in time order (:mod:`goalassign.events`); () for a static world.
    events: tuple[Event, ...] = ()

    @property
    def k(self) -> int:
        return int(self.agents.shape[0])

    @property
    def obstacle_cells(self) -> list[tuple[int, int]]:
        rows, cols = np.nonzero(self.obstacles)
        return [(int(r), int(c)) for r, c in zip(rows, cols, strict=True)]

    @property
    def goal_labels(self) -> list[str]:
        return [goal_label(i) for i in range(len(self.goals))]

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Scenario):
            return NotImplemented
        return (
            self.size == other.size
            and np.array_equal(self.agents, other.agents)
            and np.array_equal(self.goals, other.goals)
            and np.array_equal(self.obstacles, other.obstacles)
            and tuple(self.events) == tuple(other.events)
        )

    __hash__ = None  # type: ignore[assignment]

    @classmethod
    def from_cells(
        cls,
        size: int,
        agents: Any,
        goals: Any,
        obstacles: Any = (),
        *,
        name: str = "",
        meta: dict[str, Any] | None = None,
        source: str | Path | None = None,
        obstacle_rects: Any = (),
        obstacle_mask: Any = None,
    ) -> Scenario:
        """Validate raw cell lists and build a scenario (raises :class:`ScenarioError`)."""
        if isinstance(size, bool) or not isinstance(size, int | np.integer):
            raise ScenarioError(f"'size' must be an integer, got {type(size).__name__}", source)
        size = int(size)
        if size < 1 or size > MAX_SIZE:
            raise ScenarioError(f"'size' must be between 1 and {MAX_SIZE}, got {size}", source)
        a = _cells(agents, "agents", size, source)
        g = _cells(goals, "goals", size, source)
        o = _cells(obstacles, "obstacles", size, source)
        rects = _rects(obstacle_rects, size, source)
        if len(a) == 0:
            raise ScenarioError("the scenario has no agents", source)
        if len(a) != len(g):
            raise ScenarioError(f"{len(a)} agents but {len(g)} goals: the counts must match", source)
        if len(a) > MAX_AGENTS:
            raise ScenarioError(f"{len(a)} agents exceeds the limit of {MAX_AGENTS}", source)
        groups = (("agent", a), ("goal", g), ("obstacle", o))
        lin = np.concatenate([a[:, 0] * size + a[:, 1], g[:, 0] * size + g[:, 1], o[:, 0] * size + o[:, 1]])
        lin.sort()
        if (lin[1:] == lin[:-1]).any():  # find the first repeat, in file order, for the message
            seen: dict[tuple[int, int], str] = {}
            for kind, cells in groups:
                for i, (r, c) in enumerate(cells.tolist()):
                    what = f"{kind} {goal_label(i) if kind == 'goal' else i + 1}"
                    if (r, c) in seen:
                        raise ScenarioError(f"cell [{r}, {c}] is used twice ({seen[(r, c)]} and {what})", source)
                    seen[(r, c)] = what
        mask = np.zeros((size, size), dtype=bool)
        for r0, c0, r1, c1 in rects:
            mask[r0 : r1 + 1, c0 : c1 + 1] = True
        if rects:
            _refuse_covered(groups, mask, "is inside an obstacle_rects rectangle", source)
        if obstacle_mask is not None:  # the compact form (goalassign.gridmask): no cell listed twice either
            from .gridmask import decode_mask

            packed = decode_mask(obstacle_mask, size, source, ScenarioError)
            _refuse_covered(groups, packed, "is an obstacle of obstacle_mask", source)
            mask |= packed
        mask[o[:, 0], o[:, 1]] = True
        return cls(
            size=size,
            agents=a,
            goals=g,
            obstacles=mask,
            name=name,
            meta=plain_meta(meta or {}),
            obstacle_rects=rects,
        )

    @classmethod
    def from_dict(cls, data: Any, *, name: str = "", source: str | Path | None = None) -> Scenario:
        if not isinstance(data, dict):
            raise ScenarioError("expected a mapping with keys size, agents, goals, obstacles", source)
        for key in ("size", "agents", "goals"):
            if key not in data:
                raise ScenarioError(f"missing key '{key}'", source)
        unknown = set(data) - {"size", "agents", "goals", "obstacles", "obstacle_rects", "obstacle_mask", "name",
                               "meta", "events"}
        if unknown:
            raise ScenarioError(f"unknown key(s): {clip(', '.join(sorted(map(str, unknown))), 80)}", source)
        meta = data.get("meta")
        if meta is None:
            meta = {}
        if not isinstance(meta, dict):
            raise ScenarioError(f"'meta' must be a mapping, got {type(meta).__name__}", source)
        own = data.get("name")
        if own is not None and not isinstance(own, str):
            raise ScenarioError(f"'name' must be a string, got {type(own).__name__}", source)
        sc = cls.from_cells(
            data["size"],
            data["agents"],
            data["goals"],
            data.get("obstacles"),
            name=own or name,
            meta=meta,
            source=source,
            obstacle_rects=data.get("obstacle_rects"),
            obstacle_mask=data.get("obstacle_mask"),
        )
        if data.get("events") is not None:  # goalassign.events checks them against this world
            from dataclasses import replace

            from .events import parse_events

            sc = replace(sc, events=parse_events(data["events"], sc, source))
        return sc

    def to_dict(self) -> dict[str, Any]:
        """The file form: ``obstacles`` lists the cells outside ``obstacle_rects`` (all, without rects)."""
        if self.obstacle_rects:
            cells = self.obstacles.copy()
            for r0, c0, r1, c1 in self.obstacle_rects:
                cells[r0 : r1 + 1, c0 : c1 + 1] = False
            rows, cols = np.nonzero(cells)
            obstacles = np.stack([rows, cols], axis=1).tolist()
        else:
            obstacles = [list(c) for c in self.obstacle_cells]
        out: dict[str, Any] = {
            "size": self.size,
            "agents": self.agents.tolist(),
            "goals": self.goals.tolist(),
            "obstacles": obstacles,
        }
        if self.obstacle_rects:
            out["obstacle_rects"] = [list(r) for r in self.obstacle_rects]
        if self.name:
            out["name"] = self.name
        if self.meta:
            out["meta"] = self.meta
        if self.events:
            out["events"] = [e.to_dict() for e in self.events]
        return out

    def with_agents(self, agents: np.ndarray) -> Scenario:
        """Same world and goals, agents moved (no validation: for internal use)."""
        return Scenario(self.size, np.asarray(agents), self.goals, self.obstacles, self.name, self.meta,
                        self.obstacle_rects, self.events)


def plain_meta(meta: dict[Any, Any]) -> dict[str, Any]:
    """``meta`` as JSON-able data: dates and times as ISO strings, keys as strings.

    A YAML ``meta`` may hold dates (``when: 2020-01-01``) or non-string keys; the
    results store and JSON files need plain data, and a world must load the same
    way from YAML and from the JSON it is stored as.
    """
    import datetime as dt

    def plain(v: Any) -> Any:
        if isinstance(v, dict):
            return {key(k): plain(x) for k, x in v.items()}
        if isinstance(v, list | tuple):
            return [plain(x) for x in v]
        if isinstance(v, dt.date | dt.datetime | dt.time):
            return v.isoformat()
        if isinstance(v, np.integer):
            return int(v)
        if isinstance(v, np.floating):
            return float(v)
        return v

    def key(k: Any) -> str:
        if isinstance(k, str):
            return k
        if isinstance(k, dt.date | dt.datetime | dt.time):
            return k.isoformat()
        return json.dumps(k)  # 1 -> "1", true -> "true", null -> "null", as json.dumps would

    out = plain(meta)
    assert isinstance(out, dict)
    return out


def _refuse_covered(groups: Any, mask: np.ndarray, problem: str, source: str | Path | None) -> None:
    """ScenarioError for the first agent or goal (``groups``: ``(kind, cells)`` pairs) on a ``mask`` cell."""
    for kind, cells in groups:
        inside = np.flatnonzero(mask[cells[:, 0], cells[:, 1]])
        if len(inside):
            i = int(inside[0])
            r, c = cells[i].tolist()
            what = f"{kind} {goal_label(i) if kind == 'goal' else i + 1}"
            raise ScenarioError(f"cell [{r}, {c}] of {what} {problem}", source)


def _cells(value: Any, key: str, size: int, source: str | Path | None) -> np.ndarray:
    """``value`` as a ``(n, 2)`` int64 array of in-grid cells; the first bad cell raises."""
    if value is None:
        return np.zeros((0, 2), dtype=np.int64)
    if not isinstance(value, list | tuple | np.ndarray):
        raise ScenarioError(f"'{key}' must be a list of [row, col] cells, got {type(value).__name__}", source)
    fast = _cells_fast(value, size)
    if fast is not None:
        return fast
    out: list[tuple[int, int]] = []
    for i, cell in enumerate(value):
        if not isinstance(cell, list | tuple | np.ndarray) or len(cell) != 2:
            raise ScenarioError(f"{key}[{i}] must be a [row, col] pair, got {short(cell)}", source)
        rc = []
        for v in cell:
            if isinstance(v, bool) or not isinstance(v, int | np.integer):
                raise ScenarioError(f"{key}[{i}] has a non-integer coordinate: {short(list(cell))}", source)
            rc.append(int(v))
        r, c = rc
        if not (0 <= r < size and 0 <= c < size):
            raise ScenarioError(f"{key}[{i}] = [{r}, {c}] is outside the {size}x{size} grid", source)
        out.append((r, c))
    return np.asarray(out, dtype=np.int64).reshape(-1, 2)


def _cells_fast(value: Any, size: int) -> np.ndarray | None:
    """The cells as an array when all are valid (checked in C-speed passes), else None.

    None sends the caller to the cell-by-cell loop, which finds the first bad cell and
    says what is wrong with it; the result is the same either way.
    """
    if isinstance(value, np.ndarray):
        if value.ndim != 2 or value.shape[1] != 2 or value.dtype.kind not in "iu":
            return None
        arr = value.astype(np.int64)
    else:
        try:
            if not set(map(type, value)) <= {list, tuple} or set(map(len, value)) - {2}:
                return None
            if set(map(type, itertools.chain.from_iterable(value))) - {int}:
                return None  # bools, floats, strings, numpy scalars: the slow path judges them
        except TypeError:
            return None
        if not value:
            return np.zeros((0, 2), dtype=np.int64)
        try:
            arr = np.array(value, dtype=np.int64)
        except OverflowError:
            return None
    if arr.size and not ((arr >= 0).all() and (arr < size).all()):
        return None
    return arr.reshape(-1, 2)


def _rects(value: Any, size: int, source: str | Path | None) -> tuple[tuple[int, int, int, int], ...]:
    if value is None or (isinstance(value, tuple) and not value):
        return ()
    if not isinstance(value, list | tuple):
        raise ScenarioError(f"'obstacle_rects' must be a list of [row0, col0, row1, col1], got "
                            f"{type(value).__name__}", source)
    if len(value) > MAX_RECTS:
        raise ScenarioError(f"{len(value)} obstacle_rects exceeds the limit of {MAX_RECTS}", source)
    out = []
    for i, rect in enumerate(value):
        if (not isinstance(rect, list | tuple) or len(rect) != 4
                or any(isinstance(v, bool) or not isinstance(v, int | np.integer) for v in rect)):
            raise ScenarioError(f"obstacle_rects[{i}] must be four integers [row0, col0, row1, col1], "
                                f"got {short(rect)}", source)
        r0, c0, r1, c1 = (int(v) for v in rect)
        if not (0 <= r0 <= r1 < size and 0 <= c0 <= c1 < size):
            raise ScenarioError(f"obstacle_rects[{i}] = {[r0, c0, r1, c1]} is not a rectangle inside the "
                                f"{size}x{size} grid (row0 <= row1, col0 <= col1)", source)
        out.append((r0, c0, r1, c1))
    return tuple(out)


def load_scenario(path: str | Path) -> Scenario:
    """Read a ``.yaml``/``.yml``/``.json`` scenario file (raises :class:`ScenarioError`)."""
    p = Path(path)
    data = read_data(p, ScenarioError)
    return Scenario.from_dict(data, name=p.stem, source=p)


def save_scenario(scenario: Scenario, path: str | Path, *, compact: bool | None = None) -> Path:
    """Write a scenario as YAML (or JSON if the suffix is ``.json``), atomically.

    ``compact``: obstacles as an ``obstacle_mask`` (:mod:`goalassign.gridmask`)
    instead of cell lists; by default when :func:`~goalassign.gridmask.prefer_mask`
    finds it smaller (grids above 64x64 with many obstacles).
    """
    p = Path(path)
    data = scenario.to_dict()
    from .gridmask import encode_mask, prefer_mask

    if compact or (compact is None and prefer_mask(scenario.size, len(data["obstacles"]))):
        data.pop("obstacle_rects", None)
        rest = {k: v for k, v in data.items() if k != "obstacles"}
        data = {"size": rest.pop("size"), "agents": rest.pop("agents"), "goals": rest.pop("goals"),
                "obstacle_mask": encode_mask(scenario.obstacles), **rest}
    text = json.dumps(data) + "\n" if p.suffix.lower() == ".json" else _dump_yaml(data)
    return write_atomic(p, text)


def _dump_yaml(data: dict[str, Any]) -> str:
    # Flow style per cell list keeps files small and diff-friendly, like the reference format.
    lines = []
    for key, value in data.items():
        if isinstance(value, list | dict):
            # JSON is valid YAML.
            lines.append(f"{key}: " + json.dumps(value, separators=(", ", ": ")))
        else:
            lines.append(yaml.safe_dump({key: value}, sort_keys=False).strip())
    return "\n".join(lines) + "\n"
