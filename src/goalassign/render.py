"""The paper-style labeled grid image (what LLM agents see, and what replays draw).

Cell ``(row, col)`` is drawn with row 0 at the **bottom**. White cells with thin
grey grid lines; obstacles black with a white "O"; unclaimed goals red squares
with a white letter; active agents blue circles with a white number; every
other cell shows a small grey index ``r*N + c + 1``, zero-padded, counting
left to right from the bottom row. Thick coloured borders (top green, bottom
orange, left yellow, right blue) give the orientation, and a thick black
diagonal bar marks two obstacles that touch only at a corner. Claimed goals
and finished agents are not drawn.

:func:`render_state` returns PNG bytes that depend on the state only (no
timestamp, no software tag, fixed size and dpi): the same state gives the same
bytes, which the LLM cache relies on. :func:`draw_state` draws onto any
matplotlib ``Axes`` (replays, figures).
"""

from __future__ import annotations

import io
import threading
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .world import Scenario, goal_label

#: Image side in pixels (at :data:`DPI`).
SIZE_PX = 480
DPI = 100

BORDER_COLOURS = {"top": "#2e9d3a", "bottom": "#f08c00", "left": "#f2d600", "right": "#1f5fd6"}
GOAL_COLOUR = "#d62728"
AGENT_COLOUR = "#1f5fd6"
GRID_COLOUR = "#b0b0b0"
INDEX_COLOUR = "#9a9a9a"

#: Thickness of the coloured borders, as a fraction of the image side.
BORDER_FRACTION = 0.018

_lock = threading.Lock()


def corner_touches(obstacles: np.ndarray) -> list[tuple[tuple[int, int], tuple[int, int]]]:
    """Pairs of obstacle cells that touch only at a corner (both side cells free)."""
    ob = np.asarray(obstacles, dtype=bool)
    n_r, n_c = ob.shape
    out: list[tuple[tuple[int, int], tuple[int, int]]] = []
    for r in range(n_r - 1):
        for c in range(n_c - 1):
            a, b = ob[r, c], ob[r, c + 1]
            d, e = ob[r + 1, c], ob[r + 1, c + 1]
            if a and e and not b and not d:
                out.append(((r, c), (r + 1, c + 1)))
            if b and d and not a and not e:
                out.append(((r, c + 1), (r + 1, c)))
    return out


def draw_state(
    ax: Any,
    scenario: Scenario,
    positions: np.ndarray | Sequence[Sequence[int]] | None = None,
    active: np.ndarray | Sequence[bool] | None = None,
    remaining: Iterable[int] | None = None,
    *,
    indices: bool = True,
    borders: bool = True,
) -> None:
    """Draw the labeled grid of a state onto matplotlib ``ax``.

    ``positions`` (k, 2) default to the scenario's start cells, ``active`` to
    all agents, ``remaining`` to all goals. Only active agents and remaining
    goals are drawn. Font sizes scale with the axes' size in pixels.

    The phases draw in a fixed order (the PNG bytes depend on it): the white
    board, the grid lines, the obstacles, the corner bars, the goals, the
    agents, the cell indices, the borders.
    """
    n = scenario.size
    pos = np.asarray(scenario.agents if positions is None else positions, dtype=np.int64).reshape(-1, 2)
    act = np.ones(scenario.k, dtype=bool) if active is None else np.asarray(active, dtype=bool)
    rem = list(range(scenario.k)) if remaining is None else [int(g) for g in remaining]

    lay = _layout(ax, n, borders)
    _draw_board(ax, n, lay.margin)
    _draw_grid_lines(ax, n, lay.cell_pt)
    label_fs = lay.cell_pt * 0.55
    used = _draw_obstacles(ax, scenario, label_fs)
    _draw_corner_bars(ax, scenario.obstacles, lay.cell_pt)
    used |= _draw_goals(ax, scenario, rem, label_fs)
    used |= _draw_agents(ax, pos, act, label_fs)
    if indices:
        _draw_indices(ax, n, lay.cell_pt, used)
    if borders:
        _draw_borders(ax, n, lay.margin)


@dataclass(frozen=True)
class _Layout:
    """Sizes of one drawing: ``margin`` is the border thickness in cells, ``cell_pt`` one cell in points."""

    margin: float
    cell_pt: float


def _layout(ax: Any, n: int, borders: bool) -> _Layout:
    """The border thickness and the cell size of an ``n`` x ``n`` grid on ``ax`` (from its size in pixels)."""
    fig = ax.figure
    width_px = ax.get_position().width * fig.get_figwidth() * fig.dpi
    border_px = max(3.0, width_px * BORDER_FRACTION) if borders else 0.0
    margin = border_px * n / (width_px - 2 * border_px)  # border thickness in cells
    cell_pt = (width_px - 2 * border_px) / n * 72.0 / fig.dpi  # one cell, in points
    return _Layout(margin, cell_pt)


def _draw_board(ax: Any, n: int, margin: float) -> None:
    """Limits (the grid plus the borders), equal aspect, no axes, and the white board under the grid."""
    from matplotlib.patches import Rectangle

    ax.set_xlim(-margin, n + margin)
    ax.set_ylim(-margin, n + margin)
    ax.set_aspect("equal")
    ax.set_axis_off()
    ax.add_patch(Rectangle((0, 0), n, n, facecolor="white", edgecolor="none", zorder=0))


def _draw_grid_lines(ax: Any, n: int, cell_pt: float) -> None:
    """Thin grey lines between the cells (thinner on small cells)."""
    grid_lw = max(0.3, min(1.0, cell_pt * 0.03))
    lines = np.arange(n + 1)
    ax.vlines(lines, 0, n, colors=GRID_COLOUR, linewidth=grid_lw, zorder=1)
    ax.hlines(lines, 0, n, colors=GRID_COLOUR, linewidth=grid_lw, zorder=1)


def _cell_label(ax: Any, r: int, c: int, text: str, fontsize: float, zorder: float) -> None:
    """White bold text centred on cell ``(r, c)``."""
    ax.text(c + 0.5, r + 0.5, text, color="white", ha="center", va="center",
            fontsize=fontsize, fontweight="bold", zorder=zorder)


def _draw_obstacles(ax: Any, scenario: Scenario, label_fs: float) -> set[tuple[int, int]]:
    """Black cells with a white "O"; returns the cells drawn."""
    from matplotlib.patches import Rectangle

    used: set[tuple[int, int]] = set()
    for r, c in scenario.obstacle_cells:
        used.add((r, c))
        ax.add_patch(Rectangle((c, r), 1, 1, facecolor="black", edgecolor="none", zorder=2))
        _cell_label(ax, r, c, "O", label_fs * 0.8, 3)
    return used


def _draw_corner_bars(ax: Any, obstacles: np.ndarray, cell_pt: float) -> None:
    """A thick black diagonal bar across each corner where two obstacles touch only there."""
    bar_lw = max(1.5, cell_pt * 0.22)
    for (r1, c1), (r2, c2) in corner_touches(obstacles):
        # centre to centre: only the part across the shared corner shows on white
        ax.plot([c1 + 0.5, c2 + 0.5], [r1 + 0.5, r2 + 0.5], color="black", linewidth=bar_lw,
                solid_capstyle="butt", zorder=2.5)


def _label_size(label_fs: float, label: str) -> float:
    """Font size of a goal letter or agent number: smaller as the label gets longer."""
    return float(label_fs / max(1, len(label)) ** 0.5)


def _draw_goals(ax: Any, scenario: Scenario, remaining: Sequence[int], label_fs: float) -> set[tuple[int, int]]:
    """Red squares with the white letters of the remaining goals; returns the cells drawn."""
    from matplotlib.patches import Rectangle

    used: set[tuple[int, int]] = set()
    inset = 0.08
    for g in remaining:
        r, c = int(scenario.goals[g][0]), int(scenario.goals[g][1])
        used.add((r, c))
        ax.add_patch(Rectangle((c + inset, r + inset), 1 - 2 * inset, 1 - 2 * inset,
                               facecolor=GOAL_COLOUR, edgecolor="none", zorder=2))
        label = goal_label(g)
        _cell_label(ax, r, c, label, _label_size(label_fs, label), 3)
    return used


def _draw_agents(ax: Any, positions: np.ndarray, active: np.ndarray, label_fs: float) -> set[tuple[int, int]]:
    """Blue circles with the white numbers (1-based) of the active agents; returns the cells drawn."""
    from matplotlib.patches import Circle

    used: set[tuple[int, int]] = set()
    for i in np.nonzero(active)[0]:
        r, c = int(positions[i][0]), int(positions[i][1])
        used.add((r, c))
        ax.add_patch(Circle((c + 0.5, r + 0.5), 0.42, facecolor=AGENT_COLOUR, edgecolor="none", zorder=5))
        label = str(int(i) + 1)
        _cell_label(ax, r, c, label, _label_size(label_fs, label), 6)
    return used


def _draw_indices(ax: Any, n: int, cell_pt: float, used: set[tuple[int, int]]) -> None:
    """The grey index ``r*N + c + 1`` (zero-padded) of every cell not in ``used``, unless it would be unreadable."""
    width = len(str(n * n))
    idx_fs = min(cell_pt * 0.9 / max(2, width) * 0.95, cell_pt * 0.32)
    if idx_fs < 2.0:  # unreadably small on very large grids: leave them out
        return
    for r in range(n):
        for c in range(n):
            if (r, c) in used:
                continue
            ax.text(c + 0.5, r + 0.5, f"{r * n + c + 1:0{width}d}", color=INDEX_COLOUR,
                    ha="center", va="center", fontsize=idx_fs, zorder=1)


def _draw_borders(ax: Any, n: int, margin: float) -> None:
    """The thick coloured borders: top green, bottom orange, left yellow, right blue."""
    from matplotlib.patches import Rectangle

    b = margin
    ax.add_patch(Rectangle((-b, n), n + 2 * b, b, facecolor=BORDER_COLOURS["top"], edgecolor="none", zorder=7))
    ax.add_patch(Rectangle((-b, -b), n + 2 * b, b, facecolor=BORDER_COLOURS["bottom"], edgecolor="none", zorder=7))
    ax.add_patch(Rectangle((-b, 0), b, n, facecolor=BORDER_COLOURS["left"], edgecolor="none", zorder=7))
    ax.add_patch(Rectangle((n, 0), b, n, facecolor=BORDER_COLOURS["right"], edgecolor="none", zorder=7))


def render_state(
    scenario: Scenario,
    positions: np.ndarray | Sequence[Sequence[int]] | None = None,
    active: np.ndarray | Sequence[bool] | None = None,
    remaining: Iterable[int] | None = None,
    *,
    size_px: int = SIZE_PX,
) -> bytes:
    """PNG bytes of the labeled grid of a state (deterministic: same state, same bytes).

    Arguments as in :func:`draw_state`; the image is ``size_px`` square.
    """
    import matplotlib as mpl
    import matplotlib.style
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    # matplotlib's global state (rcParams, font cache) is not thread-safe; LLM agents
    # of one step may render concurrently.
    with _lock, mpl.rc_context():
        matplotlib.style.use("default")
        mpl.rcParams["svg.hashsalt"] = "goalassign"
        fig = Figure(figsize=(size_px / DPI, size_px / DPI), dpi=DPI, facecolor="white")
        FigureCanvasAgg(fig)
        ax = fig.add_axes((0.0, 0.0, 1.0, 1.0))
        draw_state(ax, scenario, positions, active, remaining)
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=DPI, facecolor="white",
                    metadata={"Software": None})
    return buf.getvalue()


def write_png(path: Any, data: bytes) -> None:
    """Write PNG bytes atomically."""
    from pathlib import Path

    from .fileio import write_atomic

    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(p, data)
