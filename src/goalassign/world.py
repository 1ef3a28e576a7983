"""Grid worlds and scenarios: the data everything else reads.

A cell is ``(row, col)`` with row 0 at the **bottom** and col 0 at the left;
"up" is row+1.  Agents are numbered 1..k in file order (that order is their
priority), goals are lettered A, B, ... in file order (``goal_label``).

Scenario files are YAML (the reference format) or JSON with the same keys::

    size: 20
    agents: [[3, 1], [3, 5]]
    goals: [[1, 4], [0, 6]]
    obstacles: [[3, 3], [4, 4]]

Everything loaded is validated; a problem raises :class:`ScenarioError`, whose
message is one line naming the file and the problem.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from .errors import InputError
from .fileio import read_data, write_atomic

#: Largest grid side accepted (a 4096x4096 grid of int32 distance fields is 64 MiB per goal).
MAX_SIZE = 4096
#: Largest number of agents (and goals) accepted.
MAX_AGENTS = 20_000

#: (drow, dcol) of the four moves in the reference tie order: up, down, left, right.
MOVES: tuple[tuple[int, int], ...] = ((1, 0), (-1, 0), (0, -1), (0, 1))
MOVE_NAMES: tuple[str, ...] = ("up", "down", "left", "right")


class ScenarioError(InputError):
    """A scenario (or file) is invalid. ``str(err)`` is a one-line message."""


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

    @property
    def k(self) -> int:
        return int(self.agents.shape[0])

    @property
    def obstacle_cells(self) -> list[tuple[int, int]]:
        rows, cols = np.nonzero(self.obstacles)
        return [(int(r), int(c)) for r, c in zip(rows, cols, strict=True)]

    @property
    def goal_labels(self) -> list[str]:
        return [goal_label(i) for i in range(self.k)]

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Scenario):
            return NotImplemented
        return (
            self.size == other.size
            and np.array_equal(self.agents, other.agents)
            and np.array_equal(self.goals, other.goals)
            and np.array_equal(self.obstacles, other.obstacles)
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
        if len(a) == 0:
            raise ScenarioError("the scenario has no agents", source)
        if len(a) != len(g):
            raise ScenarioError(f"{len(a)} agents but {len(g)} goals: the counts must match", source)
        if len(a) > MAX_AGENTS:
            raise ScenarioError(f"{len(a)} agents exceeds the limit of {MAX_AGENTS}", source)
        seen: dict[tuple[int, int], str] = {}
        for kind, cells in (("agent", a), ("goal", g), ("obstacle", o)):
            for i, (r, c) in enumerate(cells):
                what = f"{kind} {goal_label(i) if kind == 'goal' else i + 1}"
                if (r, c) in seen:
                    raise ScenarioError(f"cell [{r}, {c}] is used twice ({seen[(r, c)]} and {what})", source)
                seen[(r, c)] = what
        mask = np.zeros((size, size), dtype=bool)
        if o:
            arr = np.asarray(o, dtype=np.int64)
            mask[arr[:, 0], arr[:, 1]] = True
        return cls(
            size=size,
            agents=np.asarray(a, dtype=np.int64).reshape(-1, 2),
            goals=np.asarray(g, dtype=np.int64).reshape(-1, 2),
            obstacles=mask,
            name=name,
            meta=dict(meta or {}),
        )

    @classmethod
    def from_dict(cls, data: Any, *, name: str = "", source: str | Path | None = None) -> Scenario:
        if not isinstance(data, dict):
            raise ScenarioError("expected a mapping with keys size, agents, goals, obstacles", source)
        for key in ("size", "agents", "goals"):
            if key not in data:
                raise ScenarioError(f"missing key '{key}'", source)
        unknown = set(data) - {"size", "agents", "goals", "obstacles", "name", "meta"}
        if unknown:
            raise ScenarioError(f"unknown key(s): {', '.join(sorted(map(str, unknown)))}", source)
        meta = data.get("meta") or {}
        if not isinstance(meta, dict):
            raise ScenarioError("'meta' must be a mapping", source)
        return cls.from_cells(
            data["size"],
            data["agents"],
            data["goals"],
            data.get("obstacles") or [],
            name=str(data.get("name") or name),
            meta=meta,
            source=source,
        )

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "size": self.size,
            "agents": self.agents.tolist(),
            "goals": self.goals.tolist(),
            "obstacles": [list(c) for c in self.obstacle_cells],
        }
        if self.name:
            out["name"] = self.name
        if self.meta:
            out["meta"] = self.meta
        return out

    def with_agents(self, agents: np.ndarray) -> Scenario:
        """Same world and goals, agents moved (no validation: for internal use)."""
        return Scenario(self.size, np.asarray(agents), self.goals, self.obstacles, self.name, self.meta)


def _cells(value: Any, key: str, size: int, source: str | Path | None) -> list[tuple[int, int]]:
    if value is None:
        return []
    if not isinstance(value, list | tuple | np.ndarray):
        raise ScenarioError(f"'{key}' must be a list of [row, col] cells", source)
    out: list[tuple[int, int]] = []
    for i, cell in enumerate(value):
        if not isinstance(cell, list | tuple | np.ndarray) or len(cell) != 2:
            raise ScenarioError(f"{key}[{i}] must be a [row, col] pair, got {cell!r}", source)
        rc = []
        for v in cell:
            if isinstance(v, bool) or not isinstance(v, int | np.integer):
                raise ScenarioError(f"{key}[{i}] has a non-integer coordinate: {list(cell)!r}", source)
            rc.append(int(v))
        r, c = rc
        if not (0 <= r < size and 0 <= c < size):
            raise ScenarioError(f"{key}[{i}] = [{r}, {c}] is outside the {size}x{size} grid", source)
        out.append((r, c))
    return out


def load_scenario(path: str | Path) -> Scenario:
    """Read a ``.yaml``/``.yml``/``.json`` scenario file (raises :class:`ScenarioError`)."""
    p = Path(path)
    data = read_data(p, ScenarioError)
    return Scenario.from_dict(data, name=p.stem, source=p)


def save_scenario(scenario: Scenario, path: str | Path) -> Path:
    """Write a scenario as YAML (or JSON if the suffix is ``.json``), atomically."""
    p = Path(path)
    data = scenario.to_dict()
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
