"""``goalassign report STUDY``: the human rows beside Optimal, Greedy and Random on the study's worlds.

Writes into the study folder ``table.csv``, ``report.md``, ``report.html`` (self-contained)
and the two figures of the experiment report, using the experiment report's
table cells and figures (:mod:`goalassign.report`). To put the human rows beside
an experiment's rows on the same worlds (LLM rows included), run
``goalassign report runs/paper --study STUDY`` instead.
"""

from __future__ import annotations

import base64
import csv
import html
import io
import math
from pathlib import Path
from typing import Any

from ..errors import InputError
from ..fileio import write_atomic
from .scoring import baseline_rows, study_rows
from .store import StudyStore

STUDY_FIELDS = ("participants", "decision_s")


def _cells(r: dict[str, Any]) -> list[str]:
    from ..report import table_cells

    d = r.get("decision_s")
    return [*table_cells(r), "-" if r.get("participants") is None else str(r["participants"]),
            "-" if d is None or (isinstance(d, float) and math.isnan(d)) else f"{d:.1f}"]


def rows_for_store(study: str | Path, store_dir: str | Path, *, n_boot: int = 10_000) -> list[dict[str, Any]]:
    """The study's human rows on the worlds it shares with the experiment store in ``store_dir``.

    A world id present in both with different contents is refused (another preset, seed or file).
    """
    from ..experiment.store import Store, scenario_hash

    with Store(store_dir, create=False, readonly=True) as exp:
        hashes = {w["world"]: w["hash"] for w in exp.worlds()}
    with StudyStore(study, readonly=True) as st:
        mine = st.world_dicts()
        for wid, data in mine.items():
            if wid in hashes and hashes[wid] != scenario_hash(data):
                raise InputError(f"world {wid!r} of the study differs from the experiment's world of that id", study)
        shared = set(mine) & set(hashes)
        if not shared:
            raise InputError("the study and the experiment share no world", study)
        return study_rows(st, n_boot=n_boot, worlds=shared)


LEGEND = ("{worlds} worlds, mode {mode}, {people} participants. Mean makespan over worlds "
          "(static: the max BFS distance of the assignment, as the paper scored Optimal, Random and its human "
          "spreadsheets; otherwise the reference simulation), 95% percentile-bootstrap CI; answers of a world are "
          "averaged first. Gap: paired, per world, minus that world's optimal makespan. Decision time: mean "
          "seconds from a task's first display to its answer.")
HEADERS_EXTRA = ["Participants", "Decision time (s)"]


def _table_csv(rows: list[dict[str, Any]]) -> str:
    """``table.csv``: the experiment table's fields plus participants and decision time."""
    from ..report import TABLE_FIELDS

    fields = [*TABLE_FIELDS, *STUDY_FIELDS]
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=fields, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: ("" if r.get(k) is None else r[k]) for k in fields})
    return buf.getvalue()


def _markdown(title: str, legend: str, rows: list[dict[str, Any]], notes: list[str]) -> str:
    """``report.md``: the table, the notes and the two figures."""
    from ..report import FIG_BY_AGENTS, FIG_DISTRIBUTION, HEADERS

    headers = [*HEADERS, *HEADERS_EXTRA]
    md = [f"# {title}", "", legend, "", "| " + " | ".join(headers) + " |", "|" + "|".join("---" for _ in headers) + "|"]
    md += ["| " + " | ".join(c.replace("|", "/") for c in _cells(r)) + " |" for r in rows]
    md += ["", "## Notes", ""] + [f"- {n}" for n in notes] + [""]
    md += ["## Mean steps above Optimal by number of agents", "", f"![gap by agents]({FIG_BY_AGENTS})", "",
           "## Distribution of the gap to Optimal", "", f"![gap distribution]({FIG_DISTRIBUTION})", ""]
    return "\n".join(md)


def _html_page(title: str, legend: str, rows: list[dict[str, Any]], notes: list[str], figs: dict[str, bytes]) -> str:
    """``report.html``: the same, self-contained (figures inlined), every value escaped."""
    from ..report import HEADERS

    e = html.escape
    headers = [*HEADERS, *HEADERS_EXTRA]
    trs = "".join(f'<tr data-strategy="{e(r["strategy"])}">' + "".join(f"<td>{e(c)}</td>" for c in _cells(r)) + "</tr>"
                  for r in rows)
    imgs = "".join(f'<figure><img alt="{e(n)}" src="data:image/png;base64,{base64.b64encode(d).decode()}"></figure>'
                   for n, d in figs.items())
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{e(title)}</title>
<style>body{{font-family:system-ui,sans-serif;margin:2em auto;max-width:1150px;color:#222}}
table{{border-collapse:collapse;font-size:12px}} th,td{{border:1px solid #ccc;padding:3px 5px;text-align:right}}
td:first-child{{text-align:left}} th{{background:#f0f0f0}} img{{max-width:100%}} .legend{{font-size:13px;color:#555}}</style>
</head><body><h1>{e(title)}</h1><p class="legend">{e(legend)}</p>
<table id="table1"><thead><tr>{"".join(f"<th>{e(h)}</th>" for h in headers)}</tr></thead><tbody>{trs}</tbody></table>
<h2>Notes</h2><ul>{"".join(f"<li>{e(n)}</li>" for n in notes)}</ul><h2>Figures</h2>{imgs}</body></html>
"""


def write_study_report(folder: str | Path, *, n_boot: int = 10_000) -> dict[str, Any]:
    """Write the study's report files into ``folder``; returns their paths (as ``write_report``).

    The store is opened read-only: a damaged or foreign ``study.sqlite`` is refused in one line
    before anything is written.
    """
    from ..report import FIG_BY_AGENTS, FIG_DISTRIBUTION, fig_gap_by_agents, fig_gap_distribution

    out = Path(folder)
    with StudyStore(out, readonly=True) as store:
        cfg = store.config()
        worlds = store.worlds()
        human = study_rows(store, n_boot=n_boot)
        n_people = len(store.participants())
    paper = cfg.worlds.preset == "paper" and not cfg.worlds.overrides
    rows = baseline_rows(worlds, n_boot=n_boot, seed=cfg.worlds.seed, paper=paper) + human
    figs = {FIG_BY_AGENTS: fig_gap_by_agents(rows), FIG_DISTRIBUTION: fig_gap_distribution(rows)}
    for name, data in figs.items():
        write_atomic(out / name, data)
    write_atomic(out / "table.csv", _table_csv(rows))
    legend = LEGEND.format(worlds=len(worlds), mode=cfg.mode, people=n_people)
    notes = [f"{r['strategy']}: {r['note']}" for r in rows if r.get("note")]
    if not human:
        notes.append("No scored answers yet.")
    write_atomic(out / "report.md", _markdown(cfg.title, legend, rows, notes))
    write_atomic(out / "report.html", _html_page(cfg.title, legend, rows, notes, figs))
    return {"md": out / "report.md", "html": out / "report.html", "csv": out / "table.csv",
            "figures": [out / n for n in figs], "rows": rows}
