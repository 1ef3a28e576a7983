"""The report's figures, as PNG bytes (matplotlib, imported only when a figure is drawn).

* :func:`fig_gap_by_agents`: mean steps above Optimal by number of agents (the paper's figure);
* :func:`fig_gap_distribution`: the distribution of the per-world gap to Optimal per strategy;
* :func:`fig_lifelong_throughput`: throughput against team size, one panel per task-pool problem run at
  two or more team sizes (:func:`has_team_sizes`), one line per strategy;
* :func:`fig_view_radius`, :func:`fig_negotiation_rounds`, :func:`fig_service_time`: makespan against
  view radius, makespan and messages against negotiation rounds, and the mean service time of the
  dynamic-world rows; each has a ``has_*_rows`` test of whether the rows give it something to draw.

Each takes report rows (:class:`~goalassign.report_settings.ReportRow`, or mappings with its field
names, as a human study's rows come). The bytes are the same on every run: no timestamp or Software tag
is written.
"""

from __future__ import annotations

import io
import json
import math
import textwrap
from collections.abc import Iterable, Mapping
from typing import Any

from .report_settings import LifelongRow, ReportRow, as_rows, group_by_setting, served_text

#: What the figure functions take: typed rows, or mappings with their field names.
Rows = Iterable[ReportRow | Mapping[str, Any]]

FIG_BY_AGENTS = "fig-gap-by-agents.png"
FIG_DISTRIBUTION = "fig-gap-distribution.png"
FIG_VIEW_RADIUS = "fig-view-radius.png"
FIG_ROUNDS = "fig-negotiation-rounds.png"
FIG_SERVICE = "fig-service-time.png"
FIG_LIFELONG = "fig-lifelong-throughput.png"



#: Labels of the gap figures wrap at this many characters.
LABEL_CHARS = 36
#: About the width of one character of a 10-point label, in inches (DejaVu Sans).
CHAR_IN = 0.075


def _figure_rows(rows: Rows) -> list[ReportRow]:
    # The static Optimal row is the reference (its gap is 0 by definition); a pipeline check's gap says
    # nothing about the model it stands in for.
    return [r for r in as_rows(rows) if r.episodes and not r.pipeline_check
            and not (r.policy == "optimal" and r.column == "static")]


def _wrap(label: str, chars: int = LABEL_CHARS) -> str:
    """``label`` on lines of at most ``chars`` characters (a longer word stays whole)."""
    return "\n".join(textwrap.wrap(label, chars, break_long_words=False)) or label


def _label_inches(labels: Iterable[str], points: float = 10) -> float:
    """About the width of the widest line of ``labels`` at ``points``, in inches."""
    return CHAR_IN * points / 10 * max((len(line) for lab in labels for line in lab.split("\n")), default=0)


def gap_bars(rows: Rows) -> list[tuple[str, list[int], list[float]]]:
    """What :func:`fig_gap_by_agents` draws: (legend label, numbers of agents, mean gaps) per row with at
    least one bar; a row whose bars are all 0 says so in its label."""
    shown = _figure_rows(rows)
    ks = sorted({k for r in shown for k in r.gap_by_agents})
    out = []
    for r in shown:
        ys = [r.gap_by_agents.get(k, math.nan) for k in ks]
        if all(math.isnan(y) for y in ys):
            continue  # nothing to draw: no legend entry either
        zero = all(y == 0 for y in ys if not math.isnan(y))
        out.append((r.strategy + (" (0 at every k)" if zero else ""), ks, ys))
    return out


def draw_gap_by_agents(rows: Rows) -> Any:
    """The figure of :func:`fig_gap_by_agents` (a matplotlib Figure)."""
    bars = gap_bars(rows)
    ks = bars[0][1] if bars else []
    labels = [_wrap(label) for label, _, _ in bars]
    ncol = max(1, min(3, int(8.5 // (_label_inches(labels, 8) + 0.6)))) if labels else 1
    lines = sum(max(lab.count("\n") + 1 for lab in labels[i:i + ncol]) for i in range(0, len(labels), ncol))
    fig = _new_figure(9, 5.0 + 0.16 * lines)
    ax = fig.add_subplot(1, 1, 1)
    n = max(1, len(bars))
    width = 0.8 / n
    cmap = _colours(n)
    for j, ((_, _, ys), label) in enumerate(zip(bars, labels, strict=True)):
        xs = [i + (j - (n - 1) / 2) * width for i in range(len(ks))]
        ax.bar(xs, ys, width=width, label=label, color=cmap[j])
    ax.set_xticks(range(len(ks)), [str(k) for k in ks])
    ax.set_xlabel("number of agents")
    ax.set_ylabel("mean steps above Optimal")
    ax.set_title("Mean makespan gap to Optimal by number of agents")
    ax.axhline(0, color="black", linewidth=0.8)
    ax.grid(axis="y", alpha=0.3)
    if bars:
        fig.legend(fontsize=8, ncol=ncol, frameon=False, loc="outside lower center")
    return fig


def fig_gap_by_agents(rows: Rows) -> bytes:
    """Grouped bars: mean steps above Optimal by number of agents, one bar per strategy (a row with no
    bar to draw has no legend entry; pipeline checks and the static Optimal row are left out)."""
    return _png(draw_gap_by_agents(rows))


def fig_gap_distribution(rows: Rows) -> bytes:
    """Box plots of the per-world makespan gap to Optimal, one per strategy (pipeline checks and the
    static Optimal row left out); long labels wrap, and the figure widens with them."""
    return _png(draw_gap_distribution(rows))


def draw_gap_distribution(rows: Rows) -> Any:
    """The figure of :func:`fig_gap_distribution` (a matplotlib Figure)."""
    shown = [r for r in _figure_rows(rows) if r.gaps]
    # Step-limit failures (counted as the limit) would stretch the axis and squash every box: they
    # are left out of the boxes and counted at the right edge instead.
    kept = [[g for g, f in zip(r.gaps, r.gap_failed or (False,) * len(r.gaps), strict=True) if not f]
            for r in shown]
    n_failed = [len(r.gaps) - len(k) for r, k in zip(shown, kept, strict=True)]
    labels = [_wrap(f"{r.strategy} (n={len(k)})") for r, k in zip(shown, kept, strict=True)][::-1]
    # Each label line adds height; the width is set once the labels are measured (below).
    height = 1.3 + sum(0.45 + 0.17 * lab.count("\n") for lab in labels) if labels else 1.75
    fig = _new_figure(9.0, height)
    ax = fig.add_subplot(1, 1, 1)
    if shown:
        data = [k or [math.nan] for k in kept][::-1]
        bp = ax.boxplot(data, orientation="horizontal", patch_artist=True, showmeans=True,
                        medianprops={"color": "black"},
                        meanprops={"marker": "D", "markerfacecolor": "white", "markeredgecolor": "black",
                                   "markersize": 5})
        ax.set_yticks(range(1, len(labels) + 1), labels)
        for patch, colour in zip(bp["boxes"], _colours(len(shown))[::-1], strict=True):
            patch.set_facecolor(colour)
            patch.set_alpha(0.75)
    if any(n_failed):
        right = max((max(k) for k in kept if k), default=0.0) + 1.0
        ax.set_xlim(right=right + 0.25 * max(1.0, right))
        for y, n in zip(range(len(shown), 0, -1), n_failed, strict=True):
            if n:
                ax.annotate(f"+{n} failed", (1.0, y), xycoords=("axes fraction", "data"), xytext=(-4, 0),
                            textcoords="offset points", ha="right", va="center", fontsize=8, color="#b00")
    ax.set_xlabel("makespan minus Optimal (steps, per world; step-limit failures counted at the right)")
    ax.set_title("Distribution of the gap to Optimal (box: quartiles, diamond: mean)")
    ax.grid(axis="x", alpha=0.3)
    _widen_for(fig, ax.get_yticklabels(), plot=7.0)
    return fig


def _widen_for(fig: Any, texts: Iterable[Any], plot: float, least: float = 9.0) -> None:
    """Make ``fig`` wide enough for its widest of ``texts`` (measured) plus ``plot`` inches beside it."""
    renderer = fig.canvas.get_renderer()
    widest = max((t.get_window_extent(renderer).width for t in texts), default=0.0) / fig.dpi
    fig.set_size_inches(max(least, widest + plot), fig.get_size_inches()[1])


#: Options that make a row's place on the view-radius and the negotiation-rounds figures; the others
#: (policy, ranking, model, ...) make its line.
VIEW_KEYS = ("view_radius", "goals_known")
ROUND_KEYS = ("protocol", "rounds", "message_tokens")


def _family(r: ReportRow, drop: tuple[str, ...]) -> str:
    opts = {k: v for k, v in (r.options or {}).items() if k not in drop}
    return json.dumps(opts, sort_keys=True, default=str)


def _plotted(rows: Rows) -> list[ReportRow]:
    return [r for r in as_rows(rows) if r.options is not None and r.episodes and not math.isnan(r.mean)]


def _option(r: ReportRow, key: str) -> Any:
    return (r.options or {}).get(key)


def _yerr(rs: list[ReportRow]) -> list[list[float]]:
    return [[r.mean - r.ci_low for r in rs], [r.ci_high - r.mean for r in rs]]


def _new_figure(width: float, height: float) -> Any:
    """An empty matplotlib figure of ``width`` x ``height`` inches at 110 dpi on the Agg canvas, laid
    out by matplotlib's constrained layout (titles, labels and legends kept inside)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=110, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _png(fig: Any) -> bytes:
    """A figure's PNG bytes, cropped to what is drawn, with no Software tag (the same bytes on every run)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", metadata={"Software": None}, bbox_inches="tight", pad_inches=0.1)
    return buf.getvalue()


def has_view_rows(rows: Rows) -> bool:
    """Whether :func:`fig_view_radius` has something to draw (a row with a view radius)."""
    return any(r.setting.view_radius is not None for r in _plotted(rows))


def fig_view_radius(rows: Rows, size: int) -> bytes:
    """Mean makespan (95% CI) against view radius, one line per strategy family (greedy, each LLM
    configuration; goals known or not). The family's full-information row is the point at R = N - 1
    (there an agent sees the whole grid), and Optimal is a dashed reference line."""
    shown = _plotted(rows)
    full: dict[str, ReportRow] = {}
    lines: dict[tuple[str, bool], list[ReportRow]] = {}
    for r in shown:
        st = r.setting
        if st.view_radius is None:
            full.setdefault(_family(r, VIEW_KEYS), r)
        else:
            lines.setdefault((_family(r, VIEW_KEYS), st.goals_known), []).append(r)
    x_full = max(1, size - 1)
    fig = _new_figure(8.5, 5.2)
    ax = fig.add_subplot(1, 1, 1)
    colours = _colours(max(1, len(lines)))
    xs_all: set[int] = {x_full}
    for j, ((fam, known), rs) in enumerate(lines.items()):
        rs = sorted(rs, key=lambda r: r.setting.view_radius or 0)
        xs = [min(x_full, int(r.setting.view_radius or 0)) for r in rs]
        base = full.get(fam)
        if base is not None:
            rs, xs = [*rs, base], [*xs, x_full]
        xs_all.update(xs)
        name = base.strategy if base is not None else f"{rs[0].policy}, rank {_option(rs[0], 'ranking')}"
        label = name + (", goals known" if known else ", goals seen")
        ax.errorbar(xs, [r.mean for r in rs], yerr=_yerr(rs), marker="o", capsize=3, color=colours[j],
                    label=label)
    for r in shown:
        if r.policy == "optimal" and r.setting.paper:
            ax.axhline(r.mean, color="black", linestyle="--", linewidth=1,
                       label=f"{r.strategy} (full information)")
            break
    ticks = sorted(xs_all)
    ax.set_xticks(ticks, [f"{x}\n(full)" if x == x_full else str(x) for x in ticks])
    ax.set_xlabel(f"view radius R (Chebyshev; R = {x_full} = N - 1 is full information)")
    ax.set_ylabel("mean makespan [95% CI]")
    ax.set_title("Makespan against view radius")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, frameon=False)
    return _png(fig)


def has_round_rows(rows: Rows) -> bool:
    """Whether :func:`fig_negotiation_rounds` has something to draw (a negotiate row)."""
    return any(r.setting.negotiate for r in _plotted(rows))


def fig_negotiation_rounds(rows: Rows) -> bytes:
    """Mean makespan (95% CI) and messages per episode against negotiation rounds, one line per strategy
    family; the family's one-round row is the point at 0 rounds."""
    shown = _plotted(rows)
    lines: dict[str, list[tuple[int, ReportRow]]] = {}
    for r in shown:
        if r.setting.negotiate:
            lines.setdefault(_family(r, ROUND_KEYS), []).append((int(r.setting.rounds or 0), r))
    for r in shown:
        fam = _family(r, ROUND_KEYS)
        if ((r.options or {}).get("protocol", "one-round") == "one-round" and fam in lines
                and all(x != 0 for x, _ in lines[fam])):
            lines[fam].append((0, r))
    fig = _new_figure(11, 4.8)
    ax, ax2 = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
    colours = _colours(max(1, len(lines)))
    xs_all: set[int] = set()
    for j, pts in enumerate(lines.values()):
        pts = sorted(pts, key=lambda p: p[0])
        xs, rs = [x for x, _ in pts], [r for _, r in pts]
        xs_all.update(xs)
        base = next((r for x, r in pts if x == 0), None)
        label = (base or rs[0]).strategy
        ax.errorbar(xs, [r.mean for r in rs], yerr=_yerr(rs), marker="o", capsize=3, color=colours[j],
                    label=label)
        ax2.plot(xs, [0.0 if x == 0 else (r.messages or 0.0) for x, r in pts], marker="o",
                 color=colours[j], label=label)
    ticks = sorted(xs_all)
    for a in (ax, ax2):
        a.set_xticks(ticks, ["0\n(one round)" if x == 0 else str(x) for x in ticks])
        a.set_xlabel("negotiation rounds R before each ranking step")
        a.grid(alpha=0.3)
    ax.set_ylabel("mean makespan [95% CI]")
    ax.set_title("Makespan against negotiation rounds")
    ax2.set_ylabel("messages per episode")
    ax2.set_title("Message budget")
    ax.legend(fontsize=8, frameon=False)
    return _png(fig)


def has_service_rows(rows: Rows) -> bool:
    """Whether :func:`fig_service_time` has something to draw (a row with service times)."""
    return any(r.service_mean is not None for r in as_rows(rows))


def _service_bounds(r: ReportRow) -> tuple[float, float, float]:
    """A row's mean service time and its CI (the row has one: :func:`has_service_rows`)."""
    assert r.service_mean is not None and r.service_mean_low is not None and r.service_mean_high is not None
    return r.service_mean, r.service_mean_low, r.service_mean_high


def fig_service_time(rows: Rows) -> bytes:
    """Mean service time per goal (steps from its appearance to the arrival that serves it), 95% CI over
    worlds, one bar per row with service times (the dynamic settings), grouped by setting."""
    shown = [r for _, group in group_by_setting([r for r in as_rows(rows) if r.service_mean is not None])
             for r in group]
    settings = {r.setting for r in shown}
    fig = _new_figure(9, 1.2 + 0.45 * max(1, len(shown)))
    ax = fig.add_subplot(1, 1, 1)
    ys = list(range(len(shown), 0, -1))
    labels = [r.strategy + (f" - {r.setting.label()}" if len(settings) > 1 else "") for r in shown]
    bounds = [_service_bounds(r) for r in shown]
    means = [m for m, _, _ in bounds]
    err = [[m - lo for m, lo, _ in bounds], [hi - m for m, _, hi in bounds]]
    ax.barh(ys, means, xerr=err, color=_colours(max(1, len(shown)))[: len(shown)], alpha=0.8, capsize=3)
    for y, r, (_, _, high) in zip(ys, shown, bounds, strict=True):
        extra = []
        if r.goals_served is not None:
            extra.append(f"served {served_text(r)}")
        if r.throughput_100 is not None:
            extra.append(f"{r.throughput_100:.1f} / 100 steps")
        if extra:
            ax.annotate(", ".join(extra), (high, y), xytext=(6, 0), textcoords="offset points",
                        va="center", fontsize=7)
    if shown:
        ax.set_xlim(0, 1.45 * max(hi for _, _, hi in bounds))
    ax.set_yticks(ys, labels, fontsize=8)
    ax.set_xlabel("mean service time per goal (steps from appearance to arrival), 95% CI over worlds")
    ax.set_title("Service time in the dynamic settings")
    ax.grid(axis="x", alpha=0.3)
    return _png(fig)


def team_lines(rows: Iterable[LifelongRow]) -> dict[str, dict[str, list[tuple[int, float]]]]:
    """What :func:`fig_lifelong_throughput` draws: per problem run at two or more team sizes (in row order),
    per strategy, its (robots, throughput) points sorted by robots."""
    by_problem: dict[str, dict[str, list[tuple[int, float]]]] = {}
    for r in rows:
        by_problem.setdefault(r.problem, {}).setdefault(r.strategy, []).append((r.robots, r.throughput))
    return {p: {s: sorted(pts) for s, pts in lines.items()} for p, lines in by_problem.items()
            if len({x for pts in lines.values() for x, _ in pts}) >= 2}


def has_team_sizes(rows: Iterable[LifelongRow]) -> bool:
    """Whether :func:`fig_lifelong_throughput` has something to draw (a problem at two or more team sizes)."""
    return bool(team_lines(rows))


def fig_lifelong_throughput(rows: Iterable[LifelongRow]) -> bytes:
    """Throughput (tasks finished per step) against team size, one panel per task-pool problem run at two or
    more team sizes, one line per strategy (its execution in the legend when it is not pibt)."""
    rows = list(rows)
    panels = team_lines(rows)
    names = list(dict.fromkeys(r.strategy for r in rows))
    colours = dict(zip(names, _colours(max(1, len(names))), strict=False))
    fig = _new_figure(5.2 * max(1, len(panels)), 4.4)
    for j, (problem, lines) in enumerate(panels.items()):
        ax = fig.add_subplot(1, max(1, len(panels)), j + 1)
        xs_all: set[int] = set()
        for name, pts in lines.items():
            xs = [x for x, _ in pts]
            xs_all.update(xs)
            ax.plot(xs, [y for _, y in pts], marker="o", color=colours[name], label=name)
        ax.set_xscale("log")
        ticks = sorted(xs_all)
        ax.set_xticks(ticks, [f"{x:,}" for x in ticks])
        ax.minorticks_off()
        ax.set_xlabel("robots (team size)")
        ax.set_ylabel("throughput (tasks finished / step)")
        horizons = sorted({r.horizon for r in rows if r.problem == problem})
        ax.set_title(f"{problem} (horizon {', '.join(f'{h:,}' for h in horizons)})")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, frameon=False)
    return _png(fig)


def _colours(n: int) -> list[Any]:
    from matplotlib import colormaps

    cmap = colormaps["tab10" if n <= 10 else "tab20"]
    return [cmap(i % cmap.N) for i in range(n)]
