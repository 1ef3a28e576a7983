"""The experiment report: Table I beside the paper, its figure, and the gap distributions.

``write_report(outdir)`` reads ``outdir/results.sqlite`` and writes

* ``table.csv``   one row per strategy (the numbers of the table, unrounded);
* ``report.md``   the table, notes and figures (PNG files beside it);
* ``report.html`` the same, self-contained (figures embedded as base64 data URIs);
* ``fig-gap-by-agents.png``  mean steps above Optimal by number of agents (the paper's figure);
* ``fig-gap-distribution.png``  the distribution of makespan gaps per strategy.

Each strategy is scored on the column the paper used for it
(:func:`goalassign.scoring.scoring`: static for Optimal / Random / min-sum,
the executed makespan otherwise). Trials of a world are averaged first; the
mean and its 95% percentile-bootstrap CI are over worlds. The gap to Optimal is
paired: on every world, the strategy's makespan minus that world's optimal
makespan.
"""

from __future__ import annotations

import base64
import csv
import html
import io
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from .fileio import write_atomic
from .scoring import PAPER, scored_value, scoring
from .spec import StrategySpec
from .stats import bootstrap_ci

FIG_BY_AGENTS = "fig-gap-by-agents.png"
FIG_DISTRIBUTION = "fig-gap-distribution.png"

TABLE_FIELDS = (
    "strategy", "name", "column", "mean", "ci_low", "ci_high", "gap", "gap_low", "gap_high", "optimal_pct",
    "optimal_same_worlds", "failures", "collisions", "calls", "tokens", "cost_usd", "paper", "paper_row",
    "model", "worlds", "episodes",
)


def _spec(row: dict[str, Any]) -> StrategySpec:
    # Only the keys StrategySpec knows: stores written before f69cc3b kept template_sha in options.
    opts = {k: v for k, v in row["options"].items() if k in StrategySpec.model_fields}
    return StrategySpec.model_validate({**opts, "name": row["name"]})


def row_label(name: str, *, stand_in: str | None, worlds: int, all_worlds: int) -> str:
    """A row's name as every output shows it: a stand-in model and a partial world count say so.

    ``stand_in`` is the model that actually ran in place of the one the row names
    (None if none did); e.g. "SmolLM2-135M-Instruct, stand-in for GPT-4.1 every step (2 worlds)".
    """
    label = name
    if stand_in:
        label = f"{stand_in.split(' (')[0]}, stand-in for {name}"
    if 0 < worlds < all_worlds:
        label += f" ({worlds} world{'' if worlds == 1 else 's'})"
    return label


def compute_table(store: Any, n_boot: int = 10_000) -> list[dict[str, Any]]:
    """One dict per strategy (store order) with the numbers of the report's table."""
    episodes = store.episodes()
    by_strategy: dict[str, list[dict[str, Any]]] = {}
    for ep in episodes:
        by_strategy.setdefault(ep["strategy"], []).append(ep)
    rows = []
    for srow in store.strategies():
        name = srow["name"]
        mine = by_strategy.get(name, [])
        # The paper row is the one the file configured (a fallback model still stands in for it).
        spec = _spec(srow)
        try:
            configured = StrategySpec.model_validate({**srow["configured"], "name": name}) if srow["configured"] else spec
        except ValueError:
            configured = spec
        scored_on = scoring(spec, configured)  # the same rule as goalassign bench
        key, column = scored_on.paper_row, scored_on.column
        per_world: dict[str, list[tuple[float, float]]] = {}
        agents: dict[str, int] = {}
        for ep in mine:
            opt = ep["optimal_makespan"]
            per_world.setdefault(ep["world"], []).append(
                (scored_value(ep, column), float(opt) if opt is not None else math.nan))
            agents[ep["world"]] = int(ep["agents"])
        worlds = sorted(per_world)
        failed_worlds = {ep["world"] for ep in mine if ep["failed"]}
        values = np.array([np.mean([v for v, _ in per_world[w]]) for w in worlds], dtype=float)
        opts = np.array([np.mean([o for _, o in per_world[w]]) for w in worlds], dtype=float)
        gaps = values - opts
        ok = ~np.isnan(gaps)
        mean_ci = bootstrap_ci(values, n_boot=n_boot)
        gap_ci = bootstrap_ci(gaps[ok], n_boot=n_boot)
        n_opt = sum(1 for ep in mine if ep["optimal_makespan"] is not None
                    and scored_value(ep, column) == float(ep["optimal_makespan"]))
        by_k: dict[int, list[float]] = {}
        for w, g in zip(worlds, gaps, strict=True):
            if not math.isnan(g):
                by_k.setdefault(agents[w], []).append(float(g))

        def total(field: str, eps: list[dict[str, Any]] = mine) -> float | None:
            vals = [ep[field] for ep in eps if ep.get(field) is not None]
            return float(sum(vals)) if vals else None

        # Model answers, fresh or from the cache (a cached re-run reports the same numbers).
        stats = [ep.get("stats") or {} for ep in mine]
        answers = [float(st["calls"] or 0) + float(st.get("cache_hits") or 0)
                   for st in stats if st.get("calls") is not None]
        calls = float(sum(answers)) if answers else None
        pt, ct = total("prompt_tokens"), total("completion_tokens")
        tokens = None if pt is None and ct is None else (pt or 0) + (ct or 0)
        rows.append({
            "strategy": name, "name": name,
            "column": column,
            "mean": mean_ci.mean, "ci_low": mean_ci.low, "ci_high": mean_ci.high,
            "gap": gap_ci.mean, "gap_low": gap_ci.low, "gap_high": gap_ci.high,
            "optimal_pct": 100.0 * n_opt / len(mine) if mine else math.nan,
            "optimal_same_worlds": float(np.nanmean(opts)) if ok.any() else math.nan,
            "failures": sum(1 for ep in mine if ep["failed"]),
            "collisions": sum(int(ep["collisions"] or 0) for ep in mine),
            "calls": calls, "tokens": tokens, "cost_usd": total("cost_usd"),
            "paper": PAPER[key][1] if key else None, "paper_row": key,
            "model": srow.get("model_used") or "-",
            "worlds": len(worlds), "episodes": len(mine),
            "note": srow.get("note") or "", "skipped": bool(srow.get("skipped")),
            "fallback": bool(srow.get("fallback")), "policy": srow.get("policy"),
            "gaps": [float(g) for g in gaps[ok]],
            "gap_failed": [w in failed_worlds for w, good in zip(worlds, ok, strict=True) if good],
            "gap_by_agents": {k: float(np.mean(v)) for k, v in sorted(by_k.items())},
        })
    all_worlds = max((r["worlds"] for r in rows), default=0)
    for r in rows:
        r["partial"] = 0 < r["worlds"] < all_worlds
        r["strategy"] = row_label(r["name"], stand_in=r["model"] if r["fallback"] else None,
                                  worlds=r["worlds"], all_worlds=all_worlds)
    return rows


# ----------------------------------------------------------------------- formatting


def _csv_value(x: Any) -> Any:
    """table.csv cells: floats rounded to 4 decimals (NaN and None empty)."""
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return ""
    return round(x, 4) if isinstance(x, float) else x


def _num(x: float | None, digits: int = 2) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "-"
    return f"{x:.{digits}f}"


def _int(x: float | None) -> str:
    return "-" if x is None else f"{int(round(x)):,}"


def _ci(mean: float, lo: float, hi: float) -> str:
    if math.isnan(mean):
        return "-"
    if lo == hi:
        return f"{mean:.2f}"
    return f"{mean:.2f} [{lo:.2f}, {hi:.2f}]"


HEADERS = ("Strategy", "Mean makespan [95% CI]", "Gap to Optimal [95% CI]", "Optimal %", "Failures",
           "Collisions", "LLM calls", "Tokens", "Cost (USD)", "Paper", "Model used", "Worlds")


def table_cells(r: dict[str, Any]) -> list[str]:
    col = " (static)" if r["column"] == "static" else ""
    n = f" (n={r['worlds']})" if r.get("partial") else ""  # a mean over fewer worlds never stands bare
    return [
        r["strategy"], _ci(r["mean"], r["ci_low"], r["ci_high"]) + col + n,
        _ci(r["gap"], r["gap_low"], r["gap_high"]), _num(r["optimal_pct"], 0), str(r["failures"]),
        str(r["collisions"]), _int(r["calls"]), _int(r["tokens"]),
        "-" if r["cost_usd"] is None else f"{r['cost_usd']:.4f}",
        _num(r["paper"]), r["model"], str(r["worlds"]),
    ]


TEXT_HEADERS = ("Strategy", "Mean makespan [95% CI]", "Gap to Optimal", "Failures", "Paper", "Model used")


def text_table(rows: list[dict[str, Any]]) -> str:
    """The table as plain aligned text (what ``goalassign run`` prints at its end)."""
    body = []
    for r in rows:
        c = table_cells(r)
        body.append([c[0], c[1], _num(r["gap"]), c[4], c[9], c[10]])
    widths = [max(len(x[i]) for x in [list(TEXT_HEADERS), *body]) for i in range(len(TEXT_HEADERS))]
    lines = ["  ".join(h.ljust(w) for h, w in zip(TEXT_HEADERS, widths, strict=True)).rstrip()]
    lines.append("  ".join("-" * w for w in widths))
    lines += ["  ".join(x.ljust(w) for x, w in zip(row, widths, strict=True)).rstrip() for row in body]
    return "\n".join(lines)


# ----------------------------------------------------------------------- figures


def _figure_rows(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    # The static Optimal row is the reference (its gap is 0 by definition).
    return [r for r in rows if r["episodes"] and not (r["policy"] == "optimal" and r["column"] == "static")]


def fig_gap_by_agents(rows: list[dict[str, Any]]) -> bytes:
    """Grouped bars: mean steps above Optimal by number of agents, one bar per strategy."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    shown = _figure_rows(rows)
    ks = sorted({k for r in shown for k in r["gap_by_agents"]})
    fig = Figure(figsize=(9, 5.2 + 0.18 * max(0, len(shown) - 3)), dpi=110)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    n = max(1, len(shown))
    width = 0.8 / n
    cmap = _colours(n)
    for j, r in enumerate(shown):
        xs = [i + (j - (n - 1) / 2) * width for i in range(len(ks))]
        ys = [r["gap_by_agents"].get(k, np.nan) for k in ks]
        ax.bar(xs, ys, width=width, label=r["strategy"], color=cmap[j])
    ax.set_xticks(range(len(ks)), [str(k) for k in ks])
    ax.set_xlabel("number of agents")
    ax.set_ylabel("mean steps above Optimal")
    ax.set_title("Mean makespan gap to Optimal by number of agents")
    ax.axhline(0, color="black", linewidth=0.8)
    ax.grid(axis="y", alpha=0.3)
    if shown:
        ax.legend(fontsize=8, ncol=3, frameon=False, loc="upper center", bbox_to_anchor=(0.5, -0.13))
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", metadata={"Software": None})
    return buf.getvalue()


def fig_gap_distribution(rows: list[dict[str, Any]]) -> bytes:
    """Box plots of the per-world makespan gap to Optimal, one per strategy."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    shown = [r for r in _figure_rows(rows) if r["gaps"]]
    fig = Figure(figsize=(9, 0.9 + 0.5 * max(1, len(shown))), dpi=110)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    # Step-limit failures (counted as the limit) would stretch the axis and squash every box: they
    # are left out of the boxes and counted at the right edge instead.
    kept = [[g for g, f in zip(r["gaps"], r.get("gap_failed") or [False] * len(r["gaps"]), strict=True) if not f]
            for r in shown]
    n_failed = [len(r["gaps"]) - len(k) for r, k in zip(shown, kept, strict=True)]
    if shown:
        data = [k or [math.nan] for k in kept][::-1]
        labels = [f"{r['strategy']} (n={len(k)})" for r, k in zip(shown, kept, strict=True)][::-1]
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
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", metadata={"Software": None})
    return buf.getvalue()


def _colours(n: int) -> list[Any]:
    from matplotlib import colormaps

    cmap = colormaps["tab10" if n <= 10 else "tab20"]
    return [cmap(i % cmap.N) for i in range(n)]


# ----------------------------------------------------------------------- documents


def _meta_lines(store: Any) -> list[str]:
    runs = store.runs()
    if not runs:
        return []
    last = runs[-1]
    first = runs[0]
    return [
        f"goalassign {last['package_version']}, git commit {last['git_commit'] or 'unknown'}",
        f"experiment file {last['experiment_file'] or '(from Python)'}, hash {last['experiment_hash']}",
        f"Python {last['python']} on {last['platform']}",
        f"{len(runs)} run(s): first started {first['started']}, last ended {last['ended'] or '(running)'} "
        f"({last['status']}, executor {last['executor']}, {last['workers']} worker(s)"
        f"{', --full' if last['full'] else ''})",
    ]


def _notes(rows: list[dict[str, Any]], store: Any) -> list[str]:
    notes = []
    n_worlds = len(store.worlds())
    for r in rows:
        if r["skipped"]:
            notes.append(f"{r['strategy']}: {r['note'] or 'skipped'}")
            continue
        parts = []
        if r["note"]:
            parts.append(r["note"])
        if r["worlds"] < n_worlds:
            parts.append(f"ran on {r['worlds']} of {n_worlds} worlds; its Optimal mean on those worlds is "
                         f"{_num(r['optimal_same_worlds'])} (the gap column is paired and comparable)")
        if parts:
            notes.append(f"{r['strategy']}: " + "; ".join(parts))
    pending: dict[str, list[dict[str, Any]]] = {}
    for err in store.errors(pending=True):
        pending.setdefault(err["strategy"], []).append(err)
    for name, errs in pending.items():
        notes.append(f"{name}: {len(errs)} episode(s) ended in an error and have no result (not counted; run "
                     f"the experiment again to retry them); first: {errs[0]['world']}: {errs[0]['error']}")
    if any(r["fallback"] and r["paper_row"] for r in rows):
        notes.append("Rows named 'stand-in for ...' ran another model than the one they name (see Model used): "
                     "they test the pipeline, not that model, and their paper value is shown for reference only.")
    return notes


def write_report(outdir: str | Path, *, n_boot: int = 10_000,
                 extra_rows: list[dict[str, Any]] | None = None) -> dict[str, Any]:
    """Write the report files into ``outdir``; returns their paths (keys md, html, csv, figures).

    ``extra_rows`` (rows with :func:`compute_table`'s keys, e.g. a human study's from
    :func:`goalassign.study.scoring.study_rows`) are appended to the store's rows.
    """
    from .experiment.store import Store

    out = Path(outdir)
    with Store(out, create=False, readonly=True) as store:
        rows = compute_table(store, n_boot=n_boot) + list(extra_rows or [])
        meta = _meta_lines(store)
        notes = _notes(rows, store)
        runs = store.runs()
        n_worlds = len(store.worlds())
    title = "goalassign experiment report"
    description = ""
    if runs and runs[-1].get("experiment"):
        exp = json.loads(runs[-1]["experiment"])
        title = exp.get("title") or title
        description = exp.get("description") or ""
    shown = [r for r in rows if not r["skipped"]]

    figs = {FIG_BY_AGENTS: fig_gap_by_agents(shown), FIG_DISTRIBUTION: fig_gap_distribution(shown)}
    fig_paths = []
    for name, data in figs.items():
        _atomic_write(out / name, data)
        fig_paths.append(out / name)

    # table.csv
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(TABLE_FIELDS), extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for r in shown:
        w.writerow({k: _csv_value(r.get(k)) for k in TABLE_FIELDS})
    _atomic_write(out / "table.csv", buf.getvalue().encode())

    legend = ("Mean makespan over worlds on the column the paper scored the strategy on "
              "(static: the max BFS distance of the t=0 assignment, as the paper scored Optimal and Random; "
              "otherwise the simulated makespan), with a 95% percentile-bootstrap CI; trials of a world are "
              "averaged first. Gap: paired, per world, minus that world's optimal makespan. Optimal %: share "
              "of episodes at the optimum. Failures count runs that hit the step limit (counted as the limit). "
              "Paper: Table I of the paper (100 worlds).")

    # report.md
    md = [f"# {title}", ""]
    if description:
        md += [description.strip(), ""]
    md += [f"{n_worlds} worlds. " + legend, ""]
    md.append("| " + " | ".join(HEADERS) + " |")
    md.append("|" + "|".join("---" for _ in HEADERS) + "|")
    for r in shown:
        md.append("| " + " | ".join(c.replace("|", "/") for c in table_cells(r)) + " |")
    md.append("")
    if notes:
        md += ["## Notes", ""] + [f"- {n}" for n in notes] + [""]
    md += ["## Mean steps above Optimal by number of agents", "", f"![gap by agents]({FIG_BY_AGENTS})", "",
           "## Distribution of the gap to Optimal", "", f"![gap distribution]({FIG_DISTRIBUTION})", ""]
    if meta:
        md += ["## Provenance", ""] + [f"- {m}" for m in meta] + [""]
    _atomic_write(out / "report.md", "\n".join(md).encode())

    # report.html (self-contained)
    e = html.escape
    trs = []
    for r in shown:
        cells = "".join(f"<td>{e(c)}</td>" for c in table_cells(r))
        trs.append(f'<tr data-strategy="{e(r.get("name") or r["strategy"])}">{cells}</tr>')
    imgs = "".join(
        f'<figure><img alt="{e(alt)}" src="data:image/png;base64,{base64.b64encode(figs[name]).decode()}">'
        f"<figcaption>{e(alt)}</figcaption></figure>"
        for name, alt in ((FIG_BY_AGENTS, "Mean steps above Optimal by number of agents"),
                          (FIG_DISTRIBUTION, "Distribution of the gap to Optimal")))
    page = f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{e(title)}</title>
<style>
body{{font-family:system-ui,-apple-system,Segoe UI,Helvetica,Arial,sans-serif;margin:2em auto;max-width:1150px;color:#222}}
table{{border-collapse:collapse;font-size:12px;margin:1em 0}}
th,td{{border:1px solid #ccc;padding:3px 5px;text-align:right}} td{{white-space:nowrap}} td:nth-child(11){{white-space:normal;min-width:120px;max-width:170px}}
th{{background:#f0f0f0}} td:first-child,th:first-child,td:nth-child(11),th:nth-child(11){{text-align:left}}
tr:nth-child(even) td{{background:#fafafa}} figure{{margin:1.5em 0}} img{{max-width:100%}}
.legend{{font-size:13px;color:#555}} ul{{font-size:14px}}
</style></head><body>
<h1>{e(title)}</h1>
{f"<p>{e(description)}</p>" if description else ""}
<p class="legend">{n_worlds} worlds. {e(legend)}</p>
<table id="table1"><thead><tr>{"".join(f"<th>{e(h)}</th>" for h in HEADERS)}</tr></thead>
<tbody>{"".join(trs)}</tbody></table>
{"<h2>Notes</h2><ul>" + "".join(f"<li>{e(n)}</li>" for n in notes) + "</ul>" if notes else ""}
<h2>Figures</h2>{imgs}
{"<h2>Provenance</h2><ul>" + "".join(f"<li>{e(m)}</li>" for m in meta) + "</ul>" if meta else ""}
</body></html>
"""
    _atomic_write(out / "report.html", page.encode())
    return {"md": out / "report.md", "html": out / "report.html", "csv": out / "table.csv",
            "text": text_table(shown),
            "figures": fig_paths, "rows": rows}


def _atomic_write(path: Path, data: bytes) -> None:
    write_atomic(path, data)
