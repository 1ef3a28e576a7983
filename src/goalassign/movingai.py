"""MovingAI benchmark files (``.map`` and ``.scen``) as scenarios.

``.map`` (the "octile" grid format)::

    type octile
    height H
    width W
    map
    <H lines of W characters>

Passable: ``.`` and ``G`` (ground) and ``S`` (swamp: passable from ground in
the format's definition; we have one terrain cost, so it is free). Blocked:
``@`` and ``O`` (out of bounds), ``T`` (trees) and ``W`` (water, which ground
agents cannot enter). Any other character is an error.

``.scen`` (version 1)::

    version 1
    bucket<TAB>map<TAB>width<TAB>height<TAB>start_x<TAB>start_y<TAB>goal_x<TAB>goal_y<TAB>optimal_length

The first K lines become agents 1..K and goals A, B, ... in file order (agent
i's own goal in the file is goal i, but our problem assigns goals afresh). The
file's ``optimal_length`` is an octile length and is ignored: distances are
recomputed by 4-connected BFS.

Coordinates: MovingAI's ``(x, y)`` has x the column and y counted **down from
the top line** of the map; our cells are ``(row, col)`` with row 0 at the
**bottom**. So ``row = height - 1 - y`` and ``col = x``.

Our scenarios are square: a ``H x W`` map becomes an ``N x N`` grid with
``N = max(H, W)``; the extra rows (above the map's top line, rows ``H..N-1``)
and columns (right of it, ``W..N-1``) are obstacles, so the map keeps its
coordinates and nobody can walk into the padding. The padding is kept as (at
most two) ``obstacle_rects`` rectangles, so a 1x4096 map is a small file.

Every problem raises :class:`~goalassign.world.ScenarioError` with a one-line
message naming the file.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .fileio import read_text
from .world import MAX_SIZE, Scenario, ScenarioError

FREE_CHARS = frozenset(".GS")
BLOCKED_CHARS = frozenset("@OTW")


@dataclass(frozen=True)
class MovingAIMap:
    """A parsed ``.map``: ``blocked[y, x]`` in the file's orientation (y = 0 is the top line)."""

    height: int
    width: int
    blocked: np.ndarray
    name: str = ""


@dataclass(frozen=True)
class ScenEntry:
    """One line of a ``.scen`` file, in MovingAI coordinates."""

    bucket: int
    map_name: str
    width: int
    height: int
    start: tuple[int, int]  # (x, y)
    goal: tuple[int, int]  # (x, y)
    optimal_length: float
    line: int = 0  # 1-based line number in the file (blank lines are skipped, so not always index + 2)


def _read(path: str | Path) -> tuple[Path, list[str]]:
    p = Path(path)
    return p, read_text(p, ScenarioError).splitlines()


def _header_int(line: str, key: str, p: Path, lineno: int) -> int:
    parts = line.split()
    if len(parts) != 2 or parts[0].lower() != key:
        raise ScenarioError(f"line {lineno}: expected '{key} <number>', got {line.strip()!r}", p)
    try:
        value = int(parts[1])
    except ValueError:
        raise ScenarioError(f"line {lineno}: '{key}' must be an integer, got {parts[1]!r}", p) from None
    if not 1 <= value <= MAX_SIZE:
        raise ScenarioError(f"line {lineno}: '{key}' must be between 1 and {MAX_SIZE}, got {value}", p)
    return value


def parse_map(path: str | Path, free_chars: frozenset[str] = FREE_CHARS) -> MovingAIMap:
    """Read a MovingAI ``.map`` file (raises :class:`ScenarioError`); ``free_chars``: the passable characters."""
    p, lines = _read(path)
    lines = [ln.rstrip("\r\n") for ln in lines]
    if len(lines) < 4:
        raise ScenarioError("not a MovingAI map: expected 'type', 'height', 'width' and 'map' lines", p)
    if lines[0].split()[:1] != ["type"]:
        raise ScenarioError(f"line 1: expected 'type octile', got {lines[0].strip()!r}", p)
    height = width = None
    i = 1
    while i < len(lines) and lines[i].strip().lower() != "map":
        key = lines[i].split()[0].lower() if lines[i].split() else ""
        if key == "height":
            height = _header_int(lines[i], "height", p, i + 1)
        elif key == "width":
            width = _header_int(lines[i], "width", p, i + 1)
        else:
            raise ScenarioError(f"line {i + 1}: unexpected header line {lines[i].strip()!r}", p)
        i += 1
    if height is None or width is None:
        raise ScenarioError("the header must give both 'height' and 'width'", p)
    if i >= len(lines):
        raise ScenarioError("no 'map' line", p)
    rows = lines[i + 1 : i + 1 + height]
    if len(rows) < height:
        raise ScenarioError(f"the map has {len(rows)} grid lines, the header says height {height}", p)
    extra = [ln for ln in lines[i + 1 + height :] if ln.strip()]
    if extra:
        raise ScenarioError(f"more grid lines than the header's height {height}", p)
    blocked = np.zeros((height, width), dtype=bool)
    for y, row in enumerate(rows):
        row = row.rstrip()
        if len(row) != width:
            raise ScenarioError(f"line {i + 2 + y}: {len(row)} characters, the header says width {width}", p)
        for x, ch in enumerate(row):
            if ch in BLOCKED_CHARS:
                blocked[y, x] = True
            elif ch not in free_chars:
                raise ScenarioError(f"line {i + 2 + y}: unknown map character {ch!r} at x={x}", p)
    return MovingAIMap(height, width, blocked, p.stem)


def parse_scen(path: str | Path) -> list[ScenEntry]:
    """Read a MovingAI ``.scen`` file (version 1; raises :class:`ScenarioError`)."""
    p, lines = _read(path)
    if not lines or lines[0].split()[:1] != ["version"]:
        raise ScenarioError("line 1: expected 'version 1'", p)
    out: list[ScenEntry] = []
    for n, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        parts = line.split("\t") if "\t" in line else line.split()
        parts = [x.strip() for x in parts]
        if len(parts) != 9:
            raise ScenarioError(f"line {n}: expected 9 fields (bucket, map, width, height, start_x, start_y, "
                                f"goal_x, goal_y, optimal_length), got {len(parts)}", p)
        try:
            bucket, w, h, sx, sy, gx, gy = (int(parts[j]) for j in (0, 2, 3, 4, 5, 6, 7))
            length = float(parts[8])
        except ValueError:
            raise ScenarioError(f"line {n}: non-numeric field in {line.strip()!r}", p) from None
        out.append(ScenEntry(bucket, parts[1], w, h, (sx, sy), (gx, gy), length, n))
    return out


def to_cell(x: int, y: int, height: int) -> tuple[int, int]:
    """MovingAI ``(x, y)`` (y down from the top line) -> our ``(row, col)``: ``(height-1-y, x)``."""
    return height - 1 - y, x


def from_cell(row: int, col: int, height: int) -> tuple[int, int]:
    """Our ``(row, col)`` -> MovingAI ``(x, y)``; inverse of :func:`to_cell`."""
    return col, height - 1 - row


def load_movingai(map_file: str | Path, scen_file: str | Path, k: int) -> Scenario:
    """Scenario of the first ``k`` lines of ``scen_file`` on ``map_file``.

    The grid is square of side ``max(height, width)``, padded with obstacles
    above and to the right; see the module docstring for the coordinates.
    """
    m = parse_map(map_file)
    entries = parse_scen(scen_file)
    sp = Path(scen_file)
    if k < 1:
        raise ScenarioError(f"--agents must be >= 1, got {k}", sp)
    if len(entries) < k:
        raise ScenarioError(f"asked for {k} agents but the file has {len(entries)} lines", sp)
    n = max(m.height, m.width)
    agents: list[tuple[int, int]] = []
    goals: list[tuple[int, int]] = []
    for e in entries[:k]:
        line = e.line
        if (e.width, e.height) != (m.width, m.height):
            raise ScenarioError(f"line {line}: written for a {e.width}x{e.height} map, "
                                f"{Path(map_file).name} is {m.width}x{m.height}", sp)
        for what, (x, y) in (("start", e.start), ("goal", e.goal)):
            if not (0 <= x < m.width and 0 <= y < m.height):
                raise ScenarioError(f"line {line}: {what} ({x}, {y}) is outside the {m.width}x{m.height} map", sp)
            if m.blocked[y, x]:
                raise ScenarioError(f"line {line}: {what} ({x}, {y}) is on a blocked cell", sp)
        agents.append(to_cell(*e.start, m.height))
        goals.append(to_cell(*e.goal, m.height))
    seen: dict[tuple[int, int], str] = {}
    for kind, cells in (("start", agents), ("goal", goals)):
        for e, c in zip(entries, cells, strict=False):
            x, y = from_cell(c[0], c[1], m.height)
            if c in seen:
                raise ScenarioError(f"line {e.line}: {kind} ({x}, {y}) is also the {seen[c]}; "
                                    "agents and goals need distinct cells", sp)
            seen[c] = f"{kind} of line {e.line}"
    mask = np.ones((n, n), dtype=bool)
    mask[: m.height, : m.width] = m.blocked[::-1, :]  # our row r is the map's line height-1-r
    meta = {"map": Path(map_file).name, "scen": sp.name, "map_height": m.height, "map_width": m.width}
    # Built directly: every cell was checked above (inside the map, free, distinct), and the
    # padding stays two rectangles instead of up to 16 million listed cells.
    return Scenario(
        n, np.asarray(agents, dtype=np.int64).reshape(-1, 2), np.asarray(goals, dtype=np.int64).reshape(-1, 2),
        mask, name=f"{Path(map_file).stem}-{sp.stem}-{k}", meta=meta, obstacle_rects=padding_rects(m.height, m.width),
    )


def padding_rects(height: int, width: int) -> tuple[tuple[int, int, int, int], ...]:
    """The obstacle rectangles that square an ``height x width`` map: rows above it, columns right of it."""
    n = max(height, width)
    rects = []
    if height < n:
        rects.append((height, 0, n - 1, n - 1))
    if width < n:
        rects.append((0, width, height - 1, n - 1))
    return tuple(rects)
