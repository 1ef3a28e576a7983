"""Replays of stored episodes: an animated GIF or a self-contained HTML/SVG page.

The grid is drawn in the paper's style (via :func:`goalassign.render.draw_state`
when that module is available); each agent's path so far is traced in its own
colour, its current target ringed, and finished agents and claimed goals
disappear. For LLM strategies (whose steps were recorded) each agent's ranking,
resolved target and reasoning at each step are shown beside the grid.

Under protocol ``negotiate`` the messages of a ranking step are shown at that
step (from the step record; for stores written before step records kept them,
from the LLM message calls). Under ``navigation: llm`` each agent's move answer
at a step is shown beside it, an illegal or unparsable one marked as the stay
it became (from the move calls).
"""

from __future__ import annotations

import html
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .errors import InputError
from .fileio import atomic_path, write_atomic
from .records import EpisodeRecord
from .world import Scenario, goal_label

TRAIL_COLOURS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#9467bd", "#8c564b", "#e377c2", "#17becf", "#bcbd22",
                 "#7f7f7f", "#d62728")


@dataclass(frozen=True)
class Replay:
    """A stored episode as a replay shows it: its record (with paths and steps), its row's displayed name
    (which says when another model stood in), and the LLM calls' messages and moves per step."""

    record: EpisodeRecord
    title: str
    #: Protocol negotiate: {t: [(round, agent 0-based, text)]} from the message calls.
    message_calls: dict[int, list[tuple[int, int, str]]] = field(default_factory=dict)
    #: Navigation llm: {t: {agent 0-based: (answer or None, legal)}} from the move calls.
    move_calls: dict[int, dict[int, tuple[str | None, bool]]] = field(default_factory=dict)

    @classmethod
    def of(cls, record: EpisodeRecord) -> Replay:
        """A record's replay without call events, titled by its strategy."""
        return cls(record, record.strategy)


def load_episode(outdir: str | Path, *, world: str, strategy: str, trial: int = 0) -> tuple[Scenario, Replay]:
    """The scenario and the stored episode (with paths, steps and its LLM calls' events)."""
    from .experiment.store import Store

    with Store(outdir, create=False, readonly=True) as store:
        data = store.world(world)
        if data is None:
            known = [w["world"] for w in store.worlds()[:5]]
            raise InputError(f"no world {world!r} in the store (e.g. {', '.join(known)})", outdir)
        eps = [e for e in store.episodes(world=world, strategy=strategy, heavy=True) if e.trial == trial]
        if not eps:
            names = sorted({s["name"] for s in store.strategies()})
            hint = [n for n in names if n.lower() == strategy.lower() and n != strategy]
            raise InputError(f"no episode of strategy {strategy!r} on {world} trial {trial} "
                             + (f"(names are case-sensitive: did you mean {hint[0]!r}?)" if hint else
                                f"(strategies: {'; '.join(repr(n) for n in names)})"), outdir)
        row = next((s for s in store.strategies() if s["name"] == strategy), None)
        calls = [c for c in store.calls() if c["world"] == world and c["strategy"] == strategy
                 and c["trial"] == trial]
    title = strategy
    if row is not None and row.get("fallback"):  # the title says when another model stood in
        from .report import row_label

        title = row_label(strategy, stand_in=row.get("model_used"), worlds=0, all_worlds=0)
    messages, moves = _call_events(calls)
    return Scenario.from_dict(data, name=world), Replay(eps[0], title, messages, moves)


def _call_events(calls: list[dict[str, Any]]) -> tuple[dict[int, list[tuple[int, int, str]]],
                                                       dict[int, dict[int, tuple[str | None, bool]]]]:
    """From an episode's LLM call rows: ``message_calls`` {t: [(round, agent 0-based, text)]} of protocol
    negotiate and ``move_calls`` {t: {agent 0-based: (answer or None, legal)}} of navigation llm."""
    messages: dict[int, list[tuple[int, int, str]]] = {}
    moves: dict[int, dict[int, tuple[str | None, bool]]] = {}
    for c in calls:
        try:
            rec = json.loads(c["record"]) if isinstance(c.get("record"), str) else (c.get("record") or {})
        except ValueError:
            continue
        kind, t, agent = rec.get("kind"), c.get("t"), c.get("agent")
        if t is None or agent is None:
            continue
        if kind == "message" and rec.get("response") is not None:
            messages.setdefault(int(t), []).append((int(rec.get("round") or 1), int(agent) - 1,
                                                     str(rec["response"])))
        elif kind == "move":
            move = rec.get("move")
            moves.setdefault(int(t), {})[int(agent) - 1] = (None if move is None else str(move),
                                                            bool(rec.get("legal")))
    return {t: sorted(m) for t, m in messages.items()}, moves


def _replay(ep: Replay | EpisodeRecord) -> Replay:
    return ep if isinstance(ep, Replay) else Replay.of(ep)


def frames(sc: Scenario, ep: Replay | EpisodeRecord) -> list[dict[str, Any]]:
    """Per timestep: positions, active agents, remaining goals, targets, rankings, reasoning."""
    rp = _replay(ep)
    rec = rp.record
    k = sc.k
    paths = [[tuple(c) for c in p] for p in rec.paths] or [[tuple(a)] for a in sc.agents.tolist()]
    arrivals = rec.arrivals or [None] * k
    finished_on = rec.finished_on or [None] * k
    steps = rec.steps
    initial = rec.initial_targets or [-1] * k
    message_calls, move_calls = rp.message_calls, rp.move_calls
    horizon = max(len(p) for p in paths) - 1
    out = []
    for t in range(horizon + 1):
        pos = [list(p[min(t, len(p) - 1)]) for p in paths]
        active = [a is None or t < a for a in arrivals]
        claimed = {g for a, g in zip(arrivals, finished_on, strict=True) if a is not None and a <= t}
        remaining = [g for g in range(k) if g not in claimed]
        entry = max((s for s in steps if s.t <= t), key=lambda s: s.t, default=None)
        if entry is not None:  # 0-based in the record; goal letters only for the display
            targets = entry.targets_by_agent()
            rankings = {a: [goal_label(g) for g in r] for a, r in zip(entry.agents, entry.rankings, strict=True)}
            reasoning = {a: why for a, why in zip(entry.agents, entry.reasoning, strict=False) if why}
            status = dict(zip(entry.agents, entry.status, strict=True))
            ranked_at = entry.t
            messages = list(entry.messages) or list(message_calls.get(entry.t, ()))
        else:
            targets = {i: int(g) for i, g in enumerate(initial)}
            rankings, reasoning, status, ranked_at = {}, {}, {}, None
            messages = []
        out.append({"t": t, "positions": pos, "active": active, "remaining": remaining, "targets": targets,
                    "rankings": rankings, "reasoning": reasoning, "status": status, "ranked_at": ranked_at,
                    "messages": messages, "moves": dict(move_calls.get(t, {}))})
    return out


def _header(sc: Scenario, rp: Replay) -> str:
    rec = rp.record
    fail = " FAILED" if rec.failed else ""
    return (f"{rec.world} / {rp.title} (trial {rec.trial}): {sc.k} agents, makespan {rec.makespan}"
            f"{fail}, optimal {rec.optimal_makespan}, {rec.execution}, rank {rec.ranking}")


def _agent_lines(sc: Scenario, rp: Replay, fr: dict[str, Any], width: int = 60) -> list[str]:
    lines = []
    arrivals = rp.record.arrivals or [None] * sc.k
    for i in range(sc.k):
        a = arrivals[i]
        if not fr["active"][i]:
            g = (rp.record.finished_on or [None] * sc.k)[i]
            lines.append(f"agent {i + 1}: arrived at t={a} on {goal_label(g) if g is not None else '?'}")
            continue
        tgt = fr["targets"].get(i, -1)
        rank = fr["rankings"].get(i)
        line = f"agent {i + 1}: -> {goal_label(tgt) if tgt is not None and tgt >= 0 else 'none'}"
        if rank:
            line += f"  ranking {' > '.join(rank)}"
        if fr["status"].get(i) and fr["status"][i] != "ok":
            line += f" [{fr['status'][i]}]"
        move = fr.get("moves", {}).get(i)
        if move is not None:
            answer, legal = move
            line += f"  move {answer}" if legal else f"  move {answer or '?'}: {'illegal' if answer else 'unparsable'}, stays"
        lines.append(line)
        why = fr["reasoning"].get(i)
        if why:
            lines.append("   " + _clip(why, width - 4))
    if fr.get("messages"):
        lines.append(f"messages before the ranking at t={fr['ranked_at']}:")
        lines += [f"  round {r}, agent {a + 1}: " + _clip(text, width - 20) for r, a, text in fr["messages"]]
    return lines


def _clip(text: Any, width: int) -> str:
    one = " ".join(str(text).split())
    return one[: max(1, width)] + "..." if len(one) > width + 3 else one


# ------------------------------------------------------------------------------- GIF


def _draw_grid(ax: Any, sc: Scenario, fr: dict[str, Any]) -> None:
    try:
        from .render import draw_state

        draw_state(ax, sc, np.asarray(fr["positions"]), np.asarray(fr["active"]), fr["remaining"])
        return
    except ImportError:  # render.py not there: a minimal drawing
        pass
    from matplotlib.patches import Circle, Rectangle

    n = sc.size
    ax.set_xlim(0, n)
    ax.set_ylim(0, n)
    ax.set_aspect("equal")
    ax.set_axis_off()
    ax.vlines(range(n + 1), 0, n, colors="#b0b0b0", linewidth=0.5)
    ax.hlines(range(n + 1), 0, n, colors="#b0b0b0", linewidth=0.5)
    for r, c in sc.obstacle_cells:
        ax.add_patch(Rectangle((c, r), 1, 1, color="black"))
    for g in fr["remaining"]:
        r, c = sc.goals[g]
        ax.add_patch(Rectangle((c + 0.08, r + 0.08), 0.84, 0.84, color="#d62728"))
        ax.text(c + 0.5, r + 0.5, goal_label(g), color="white", ha="center", va="center", fontsize=7)
    for i, (r, c) in enumerate(fr["positions"]):
        if fr["active"][i]:
            ax.add_patch(Circle((c + 0.5, r + 0.5), 0.42, color="#1f5fd6", zorder=5))
            ax.text(c + 0.5, r + 0.5, str(i + 1), color="white", ha="center", va="center", fontsize=7, zorder=6)


def write_gif(sc: Scenario, ep: Replay | EpisodeRecord, out: Path, fps: float = 2.0) -> None:
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.animation import FuncAnimation, PillowWriter
    from matplotlib.figure import Figure

    rp = _replay(ep)
    frs = frames(sc, rp)
    fig = Figure(figsize=(11, 5.6), dpi=80)
    ax = fig.add_axes((0.01, 0.02, 0.5, 0.86))
    side = fig.add_axes((0.53, 0.02, 0.46, 0.86))
    paths = rp.record.paths

    def draw(j: int) -> list[Any]:
        fr = frs[j]
        ax.clear()
        side.clear()
        side.set_axis_off()
        _draw_grid(ax, sc, fr)
        for i, p in enumerate(paths):
            pts = np.asarray(p[: min(len(p), fr["t"] + 1)], dtype=float)
            colour = TRAIL_COLOURS[i % len(TRAIL_COLOURS)]
            if len(pts) > 1:
                ax.plot(pts[:, 1] + 0.5, pts[:, 0] + 0.5, color=colour, linewidth=2, alpha=0.8, zorder=4)
            tgt = fr["targets"].get(i, -1)
            if fr["active"][i] and tgt is not None and tgt >= 0:
                r, c = sc.goals[tgt]
                ax.add_patch(_ring(c + 0.5, r + 0.5, colour))
        fig.suptitle(_header(sc, rp) + f"    t = {fr['t']}", fontsize=10)
        lines = _agent_lines(sc, rp, fr, width=70)
        side.text(0, 1, "\n".join(lines[:40]), va="top", ha="left", family="monospace", fontsize=8,
                  transform=side.transAxes)
        return []

    anim = FuncAnimation(fig, draw, frames=len(frs), blit=False)
    with atomic_path(out) as tmp:
        anim.save(str(tmp), writer=PillowWriter(fps=fps))  # type: ignore[arg-type,unused-ignore]


def _ring(x: float, y: float, colour: str) -> Any:
    from matplotlib.patches import Circle

    return Circle((x, y), 0.62, fill=False, edgecolor=colour, linewidth=2.2, zorder=6)


# ------------------------------------------------------------------------------- HTML


def html_cell(n: int) -> int:
    """The side of a grid cell in the HTML replay's SVG, in pixels (8 to 32, about 640 px in all)."""
    return max(8, min(32, 640 // n))


def _svg_board(sc: Scenario, cell: int) -> list[str]:
    """The SVG elements of the fixed board: white ground, grid lines, obstacles (``O``) and, on cells
    of 16 px or more, each free cell's 1-based index (row-major from the bottom row) in grey."""
    n = sc.size
    side = n * cell

    def y(r: int) -> int:
        return (n - 1 - r) * cell

    parts = [f'<rect x="0" y="0" width="{side}" height="{side}" fill="white"/>']
    for i in range(n + 1):
        parts.append(f'<line x1="{i * cell}" y1="0" x2="{i * cell}" y2="{side}" stroke="#b0b0b0" stroke-width="0.6"/>')
        parts.append(f'<line x1="0" y1="{i * cell}" x2="{side}" y2="{i * cell}" stroke="#b0b0b0" stroke-width="0.6"/>')
    fs = cell * 0.5
    for r, c in sc.obstacle_cells:
        parts.append(f'<rect x="{c * cell}" y="{y(r)}" width="{cell}" height="{cell}" fill="black"/>'
                     f'<text x="{c * cell + cell / 2}" y="{y(r) + cell / 2}" font-size="{fs:.1f}" fill="white" '
                     f'text-anchor="middle" dominant-baseline="central">O</text>')
    goal_cells = {(int(r), int(c)) for r, c in sc.goals}
    obstacle_cells = set(sc.obstacle_cells)
    width = len(str(n * n))
    if cell >= 16:
        ifs = min(cell * 0.9 / max(2, width), cell * 0.32)
        for r in range(n):
            for c in range(n):
                if (r, c) not in goal_cells and (r, c) not in obstacle_cells:
                    parts.append(f'<text x="{c * cell + cell / 2}" y="{y(r) + cell / 2}" font-size="{ifs:.1f}" '
                                 f'fill="#9a9a9a" text-anchor="middle" dominant-baseline="central">'
                                 f'{r * n + c + 1:0{width}d}</text>')
    return parts


def _svg_pieces(sc: Scenario, cell: int) -> list[str]:
    """The SVG elements the page's script moves or hides per step: each goal (``goal{g}``), each agent's
    trail (``trail{i}``), target ring (``ring{i}``) and disc (``agent{i}``)."""
    n = sc.size
    fs = cell * 0.5
    parts = []
    for g in range(sc.k):
        r, c = (int(v) for v in sc.goals[g])
        y = (n - 1 - r) * cell
        parts.append(f'<g id="goal{g}"><rect x="{c * cell + 2}" y="{y + 2}" width="{cell - 4}" height="{cell - 4}" '
                     f'fill="#d62728"/><text x="{c * cell + cell / 2}" y="{y + cell / 2}" font-size="{fs:.1f}" '
                     f'fill="white" font-weight="bold" text-anchor="middle" dominant-baseline="central">'
                     f'{goal_label(g)}</text></g>')
    for i in range(sc.k):
        colour = TRAIL_COLOURS[i % len(TRAIL_COLOURS)]
        parts.append(f'<polyline id="trail{i}" fill="none" stroke="{colour}" stroke-width="{max(2, cell // 8)}" '
                     f'stroke-opacity="0.8" points=""/>')
        parts.append(f'<circle id="ring{i}" r="{cell * 0.62:.1f}" fill="none" stroke="{colour}" stroke-width="2.5"/>')
    for i in range(sc.k):
        parts.append(f'<g id="agent{i}"><circle r="{cell * 0.42:.1f}" fill="#1f5fd6"/><text font-size="{fs:.1f}" '
                     f'fill="white" font-weight="bold" text-anchor="middle" dominant-baseline="central">{i + 1}</text></g>')
    return parts


def svg_grid(sc: Scenario, cell: int) -> str:
    """The replay's ``<svg id="grid">``: the board, the moving pieces, and the paper's coloured borders
    (green top, orange bottom, yellow left, blue right)."""
    side = sc.size * cell
    b = max(3, cell // 5)
    borders = (f'<rect x="{-b}" y="{-b}" width="{side + 2 * b}" height="{b}" fill="#2e9d3a"/>'
               f'<rect x="{-b}" y="{side}" width="{side + 2 * b}" height="{b}" fill="#f08c00"/>'
               f'<rect x="{-b}" y="0" width="{b}" height="{side}" fill="#f2d600"/>'
               f'<rect x="{side}" y="0" width="{b}" height="{side}" fill="#1f5fd6"/>')
    return (f'<svg id="grid" xmlns="http://www.w3.org/2000/svg" viewBox="{-b} {-b} {side + 2 * b} {side + 2 * b}" '
            f'width="{side + 2 * b}" height="{side + 2 * b}">{"".join(_svg_board(sc, cell) + _svg_pieces(sc, cell))}'
            f'{borders}</svg>')


def html_payload(sc: Scenario, ep: Replay | EpisodeRecord, frs: list[dict[str, Any]], cell: int) -> dict[str, Any]:
    """The data the page's script animates: grid geometry, paths, goals and per step the side text,
    active agents, remaining goals, positions and targets (agent keys as strings)."""
    rp = _replay(ep)
    return {
        "n": sc.size, "cell": cell, "k": sc.k, "paths": [[list(c) for c in p] for p in rp.record.paths],
        "goals": sc.goals.tolist(),
        "frames": [{"t": f["t"], "lines": _agent_lines(sc, rp, f, width=400), "active": f["active"],
                    "remaining": f["remaining"], "positions": f["positions"],
                    "targets": {str(i): g for i, g in f["targets"].items()}} for f in frs],
    }


def html_page(title: str, svg: str, payload: dict[str, Any], n_frames: int, fps: float) -> str:
    """The self-contained replay page: ``title`` (HTML-escaped here), play button and step slider, the
    SVG and the side text, and the script that shows step j of ``payload`` (embedded as JSON)."""
    title = html.escape(title)
    data = json.dumps(payload).replace("</", "<\\/")
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{title}</title>
<style>body{{font-family:system-ui,sans-serif;margin:1em}} #wrap{{display:flex;gap:1.5em;align-items:flex-start}}
#side{{font-family:ui-monospace,monospace;font-size:12px;white-space:pre-wrap;max-width:560px}}
#controls{{margin:.6em 0}}</style></head><body>
<h3>{title}</h3>
<div id="controls"><button id="play">play</button> <input id="slider" type="range" min="0" max="{n_frames - 1}" value="0">
 <span id="tlabel">t = 0</span></div>
<div id="wrap">{svg}<div id="side"></div></div>
<script>
const D = {data};
const fps = {fps};
function xy(rc) {{ return [rc[1] * D.cell + D.cell / 2, (D.n - 1 - rc[0]) * D.cell + D.cell / 2]; }}
function show(j) {{
  const f = D.frames[j];
  for (let i = 0; i < D.k; i++) {{
    const a = document.getElementById('agent' + i), [x, y] = xy(f.positions[i]);
    a.setAttribute('transform', `translate(${{x}},${{y}})`);
    a.style.display = f.active[i] ? '' : 'none';
    const p = D.paths[i] || [];
    document.getElementById('trail' + i).setAttribute('points',
      p.slice(0, f.t + 1).map(c => xy(c).join(',')).join(' '));
    const ring = document.getElementById('ring' + i), g = f.targets[String(i)];
    if (f.active[i] && g !== undefined && g >= 0) {{
      const [gx, gy] = xy(D.goals[g]); ring.setAttribute('cx', gx); ring.setAttribute('cy', gy); ring.style.display = '';
    }} else ring.style.display = 'none';
  }}
  for (let g = 0; g < D.k; g++) document.getElementById('goal' + g).style.display = f.remaining.includes(g) ? '' : 'none';
  document.getElementById('side').textContent = f.lines.join('\\n');
  document.getElementById('tlabel').textContent = 't = ' + f.t;
  document.getElementById('slider').value = j;
}}
let j = 0, timer = null;
document.getElementById('slider').oninput = e => {{ j = +e.target.value; show(j); }};
document.getElementById('play').onclick = () => {{
  if (timer) {{ clearInterval(timer); timer = null; document.getElementById('play').textContent = 'play'; return; }}
  document.getElementById('play').textContent = 'pause';
  timer = setInterval(() => {{ j = (j + 1) % D.frames.length; show(j); }}, 1000 / fps);
}};
show(0);
</script></body></html>
"""


def write_html(sc: Scenario, ep: Replay | EpisodeRecord, out: Path, fps: float = 2.0) -> None:
    """Write the episode as a self-contained HTML page (an SVG grid animated by a short script) to ``out``."""
    rp = _replay(ep)
    cell = html_cell(sc.size)
    frs = frames(sc, rp)
    page = html_page(_header(sc, rp), svg_grid(sc, cell), html_payload(sc, rp, frs, cell), len(frs), fps)
    write_atomic(out, page)


def write_replay(outdir: str | Path, *, world: str, strategy: str, out: str | Path, trial: int = 0,
                 fps: float = 2.0) -> Path:
    """Animate a stored episode into ``out`` (.gif or .html, chosen by the suffix)."""
    path = Path(out)
    suffix = path.suffix.lower()
    if suffix not in (".gif", ".html", ".htm"):
        raise InputError(f"--out must end in .gif or .html, got {path.name!r}")
    sc, ep = load_episode(outdir, world=world, strategy=strategy, trial=trial)
    path.parent.mkdir(parents=True, exist_ok=True)
    if suffix == ".gif":
        write_gif(sc, ep, path, fps)
    else:
        write_html(sc, ep, path, fps)
    return path
