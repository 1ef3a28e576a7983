"""The experiment report: Table I beside the paper, its figure, and the gap distributions.

``write_report(outdir)`` reads ``outdir/results.sqlite`` and writes

* ``table.csv``   one row per strategy (the numbers of the table, unrounded);
* ``report.md``   the table, notes and figures (PNG files beside it);
* ``report.html`` the same, self-contained (figures embedded as base64 data URIs);
* ``fig-gap-by-agents.png``  mean steps above Optimal by number of agents (the paper's figure);
* ``fig-gap-distribution.png``  the distribution of makespan gaps per strategy;
* ``fig-view-radius.png``, ``fig-negotiation-rounds.png``, ``fig-service-time.png``  makespan against
  view radius, makespan (and messages) against negotiation rounds, and the mean service time of the
  dynamic-world rows, each only when the run has the rows it needs (drawn by
  :mod:`goalassign.report_figures`).

The steps, one function each: :func:`read_inputs` (the store), :func:`compute_table` (one
:func:`strategy_row` per strategy, a :class:`~goalassign.report_settings.ReportRow`), :func:`layout`
(sections), :func:`render_figures`, then :func:`table_csv`, :func:`markdown_report` and
:func:`html_report`, written atomically.

The columns are data: :data:`COLUMNS` is one list of :class:`Column` (header, table.csv fields, cell,
which settings it applies to), from which the Markdown and HTML tables, table.csv and the plain-text
table are all built. A new column is one entry there (and a field of ``ReportRow`` if it needs one).

Rows are grouped by :class:`~goalassign.report_settings.Setting` (full information or a view radius, one round or negotiate with R
rounds, a static or a dynamic world, BFS or LLM navigation; :func:`~goalassign.report_settings.setting_of`): each setting is its own
table section, with the columns that apply to it, so nothing is compared across settings. Paper numbers
stand only beside rows of the paper's own setting. A report of one setting, the paper's, is the single
table it always was.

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
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from .fileio import write_atomic
from .records import EpisodeRecord

# The figure and setting names are also importable from here, as they were before their modules split off
# (goalassign.study.report and the tests import them from goalassign.report).
from .report_figures import (
    FIG_BY_AGENTS,
    FIG_DISTRIBUTION,
    FIG_LIFELONG,
    FIG_ROUNDS,
    FIG_SERVICE,
    FIG_VIEW_RADIUS,
    fig_gap_by_agents,
    fig_gap_distribution,
    fig_lifelong_throughput,
    fig_negotiation_rounds,
    fig_service_time,
    fig_view_radius,
    has_round_rows,
    has_service_rows,
    has_team_sizes,
    has_view_rows,
)
from .report_settings import (
    LifelongRow,
    ReportRow,
    Setting,
    as_row,
    as_rows,
    group_by_setting,
    served_text,
    setting_of,
)
from .scoring import PAPER, Scoring, scored_value, scoring
from .spec import StrategySpec
from .stats import MeanCI, bootstrap_ci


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


@dataclass(frozen=True)
class PairedStats:
    """A row's per-world numbers: trials of a world averaged first, then means and 95% bootstrap CIs
    over worlds, and the gap to each world's optimal makespan paired per world."""

    #: The worlds, sorted; per world, the mean scored makespan and the mean optimal makespan (NaN if none).
    worlds: list[str]
    values: np.ndarray
    opts: np.ndarray
    #: ``values - opts``, and where it is defined (a world with an optimal makespan).
    gaps: np.ndarray
    ok: np.ndarray
    #: The mean of ``values`` and of the defined gaps, each with its CI.
    mean_ci: MeanCI
    gap_ci: MeanCI
    #: The mean defined gap by number of agents (ascending).
    gap_by_agents: dict[int, float]


def paired_stats(per_world: Mapping[str, list[tuple[float, float]]], agents: Mapping[str, int],
                 n_boot: int) -> PairedStats:
    """:class:`PairedStats` of (scored value, optimal makespan) pairs by world; ``agents`` is each
    world's number of agents."""
    worlds = sorted(per_world)
    values = np.array([np.mean([v for v, _ in per_world[w]]) for w in worlds], dtype=float)
    opts = np.array([np.mean([o for _, o in per_world[w]]) for w in worlds], dtype=float)
    gaps = values - opts
    ok = ~np.isnan(gaps)
    mean_ci = bootstrap_ci(values, n_boot=n_boot)
    gap_ci = bootstrap_ci(gaps[ok], n_boot=n_boot)
    by_k: dict[int, list[float]] = {}
    for w, g in zip(worlds, gaps, strict=True):
        if not math.isnan(g):
            by_k.setdefault(agents[w], []).append(float(g))
    return PairedStats(worlds=worlds, values=values, opts=opts, gaps=gaps, ok=ok, mean_ci=mean_ci,
                       gap_ci=gap_ci, gap_by_agents={k: float(np.mean(v)) for k, v in sorted(by_k.items())})


def _scored_on(srow: dict[str, Any]) -> tuple[StrategySpec, Scoring]:
    """A stored strategy's spec and how it is scored (the same rule as goalassign bench). The paper row
    is the one the file configured (a fallback model still stands in for it)."""
    spec = _spec(srow)
    try:
        configured = (StrategySpec.model_validate({**srow["configured"], "name": srow["name"]})
                      if srow["configured"] else spec)
    except ValueError:
        configured = spec
    return spec, scoring(spec, configured)


def _total(episodes: list[EpisodeRecord], field: str) -> float | None:
    """The sum of the stats counter ``field`` over the episodes that have it (None if none has)."""
    vals = [ep.stats[field] for ep in episodes if ep.stats.get(field) is not None]
    return float(sum(vals)) if vals else None


def _model_usage(episodes: list[EpisodeRecord]) -> dict[str, float | None]:
    """A row's LLM ``calls`` (answers, fresh or from the cache: a cached re-run reports the same numbers),
    ``tokens`` (prompt plus completion) and ``cost_usd``, None where no episode has them."""
    stats = [ep.stats for ep in episodes]
    answers = [float(st["calls"] or 0) + float(st.get("cache_hits") or 0)
               for st in stats if st.get("calls") is not None]
    pt, ct = _total(episodes, "prompt_tokens"), _total(episodes, "completion_tokens")
    return {"calls": float(sum(answers)) if answers else None,
            "tokens": None if pt is None and ct is None else (pt or 0) + (ct or 0),
            "cost_usd": _total(episodes, "cost_usd")}


def strategy_row(srow: dict[str, Any], mine: list[EpisodeRecord], n_boot: int) -> ReportRow:
    """The table row of one stored strategy ``srow`` from its episodes ``mine`` (before
    :func:`_label_rows` sets its displayed name)."""
    name = srow["name"]
    spec, scored_on = _scored_on(srow)
    key, column = scored_on.paper_row, scored_on.column
    per_world: dict[str, list[tuple[float, float]]] = {}
    agents: dict[str, int] = {}
    for ep in mine:
        opt = ep.optimal_makespan
        per_world.setdefault(ep.world, []).append(
            (scored_value(ep, column), float(opt) if opt is not None else math.nan))
        agents[ep.world] = ep.agents
    ps = paired_stats(per_world, agents, n_boot)
    by_trial: dict[int, list[float]] = {}
    for ep in mine:
        by_trial.setdefault(ep.trial, []).append(scored_value(ep, column))
    failed_worlds = {ep.world for ep in mine if ep.failed}
    n_opt = sum(1 for ep in mine if ep.optimal_makespan is not None
                and scored_value(ep, column) == float(ep.optimal_makespan))
    setting = setting_of(spec, [ep.stats for ep in mine])
    if not setting.paper:
        key = None  # settings beyond the paper's never stand beside a paper number
    usage = _model_usage(mine)
    return ReportRow(
        strategy=name, name=name, column=column,
        mean=ps.mean_ci.mean, ci_low=ps.mean_ci.low, ci_high=ps.mean_ci.high,
        gap=ps.gap_ci.mean, gap_low=ps.gap_ci.low, gap_high=ps.gap_ci.high,
        optimal_pct=100.0 * n_opt / len(mine) if mine and ps.ok.any() else math.nan,
        optimal_same_worlds=float(np.nanmean(ps.opts)) if ps.ok.any() else math.nan,
        failures=sum(1 for ep in mine if ep.failed),
        collisions=sum(ep.collisions for ep in mine),
        calls=usage["calls"], tokens=usage["tokens"], cost_usd=usage["cost_usd"],
        paper=PAPER[key][1] if key else None, paper_row=key,
        model=srow.get("model_used") or "-",
        worlds=len(ps.worlds), episodes=len(mine),
        note=srow.get("note") or "", skipped=bool(srow.get("skipped")),
        fallback=bool(srow.get("fallback")), policy=srow.get("policy"),
        gaps=tuple(float(g) for g in ps.gaps[ps.ok]),
        gap_failed=tuple(w in failed_worlds for w, good in zip(ps.worlds, ps.ok, strict=True) if good),
        gap_by_agents=ps.gap_by_agents,
        trial_means=tuple(float(np.mean(v)) for _, v in sorted(by_trial.items())) if len(by_trial) > 1 else (),
        setting=setting, options=dict(srow["options"]),
        **_setting_stats(mine, n_boot),
    )


def _label_rows(rows: list[ReportRow]) -> list[ReportRow]:
    """The rows with ``partial`` set (ran on fewer worlds than the most any row ran on) and their
    displayed name (``strategy``, :func:`row_label`)."""
    all_worlds = max((r.worlds for r in rows), default=0)
    return [replace(r, partial=0 < r.worlds < all_worlds,
                    strategy=row_label(r.name, stand_in=r.model if r.fallback else None,
                                       worlds=r.worlds, all_worlds=all_worlds))
            for r in rows]


def _by_strategy(store: Any) -> dict[str, list[EpisodeRecord]]:
    by_strategy: dict[str, list[EpisodeRecord]] = {}
    for ep in store.episodes():
        by_strategy.setdefault(ep.strategy, []).append(ep)
    return by_strategy


def is_task_pool(srow: Mapping[str, Any], mine: Sequence[EpisodeRecord]) -> bool:
    """Whether a stored strategy runs lifelong task pools (its options have a horizon, or its episodes carry
    the task-pool stats): its rows are in the "Lifelong task pools" table, never the makespan table (a
    makespan of "the horizon" is not a result)."""
    return (srow.get("options") or {}).get("horizon") is not None or any(ep.stats.pool is not None for ep in mine)


def compute_table(store: Any, n_boot: int = 10_000) -> list[ReportRow]:
    """One :class:`ReportRow` per strategy (store order) with the numbers of the report's table; the
    task-pool strategies (:func:`is_task_pool`) are :func:`compute_lifelong`'s."""
    by_strategy = _by_strategy(store)
    return _label_rows([strategy_row(srow, by_strategy.get(srow["name"], []), n_boot)
                        for srow in store.strategies() if not is_task_pool(srow, by_strategy.get(srow["name"], []))])


def _problem(store: Any, wid: str) -> str:
    """The problem a task-pool world was made from: its LoRR problem file's stem, else the world id."""
    meta = (store.world(wid) or {}).get("meta") or {}
    return Path(str(meta["lorr"])).stem if meta.get("lorr") else wid


def lifelong_row(strategy: str, world: str, problem: str, mine: Sequence[EpisodeRecord]) -> LifelongRow:
    """The :class:`~goalassign.report_settings.LifelongRow` of one strategy's episodes on one world (each
    with the task-pool stats), its trials averaged."""
    pools = [ep.stats.pool for ep in mine if ep.stats.pool is not None]

    def mean(values: Sequence[float]) -> float:
        return float(np.mean(values))

    services = [p.service_mean for p in pools if p.service_mean is not None]
    maxes = [p.service_max for p in pools if p.service_max is not None]
    return LifelongRow(
        strategy=strategy, world=world, problem=problem, execution="/".join(sorted({ep.execution for ep in mine})),
        robots=mine[0].agents, pool=pools[0].size, horizon=pools[0].horizon, episodes=len(pools),
        tasks_finished=mean([p.tasks_finished for p in pools]), throughput=mean([p.throughput for p in pools]),
        service_mean=mean(services) if services else None, service_max=max(maxes) if maxes else None,
        idle_agent_steps=mean([p.idle_agent_steps for p in pools]),
        reassignments=mean([p.reassignments for p in pools]), conflicts=mean([p.conflicts for p in pools]),
        collisions=mean([ep.collisions for ep in mine]), step_ms_mean=mean([p.step_ms_mean for p in pools]),
        step_ms_max=max(p.step_ms_max for p in pools),
    )


def compute_lifelong(store: Any) -> list[LifelongRow]:
    """One :class:`~goalassign.report_settings.LifelongRow` per task-pool strategy and world (strategies in
    store order, worlds in theirs), from the episodes that carry the task-pool stats."""
    by_strategy = _by_strategy(store)
    order = {w["world"]: i for i, w in enumerate(store.worlds())}
    problems: dict[str, str] = {}
    rows = []
    for srow in store.strategies():
        mine = [ep for ep in by_strategy.get(srow["name"], []) if ep.stats.pool is not None]
        by_world: dict[str, list[EpisodeRecord]] = {}
        for ep in mine:
            by_world.setdefault(ep.world, []).append(ep)
        for wid in sorted(by_world, key=lambda w: (order.get(w, len(order)), w)):
            if wid not in problems:
                problems[wid] = _problem(store, wid)
            rows.append(lifelong_row(srow["name"], wid, problems[wid], by_world[wid]))
    return rows


def _pool_notes(store: Any, rows: Sequence[LifelongRow]) -> list[str]:
    """One line per task-pool problem of the rules its file states that are not modelled (its task list's
    notes: rotation ticks, footprints, delays)."""
    out: dict[str, str] = {}
    for r in rows:
        if r.problem not in out:
            meta = (store.world(r.world) or {}).get("meta") or {}
            notes = (meta.get("lifelong") or {}).get("notes")
            out[r.problem] = f"{r.problem}: {notes}" if notes else ""
    return [n for n in out.values() if n]


def _setting_stats(episodes: list[EpisodeRecord], n_boot: int) -> dict[str, Any]:
    """The setting-specific numbers of a row (:data:`SETTING_FIELDS`), None where no episode has them."""
    stats = [ep.stats for ep in episodes]

    def mean(field: str) -> float | None:
        vals = [float(st[field]) for st in stats if st.get(field) is not None]
        return float(np.mean(vals)) if vals else None

    out: dict[str, Any] = {f: mean(f) for f in ("messages", "message_tokens", "invalid_moves", "nav_calls",
                                               "goals_served", "goals_total", "throughput_100")}
    maxes = [int(st["service_max"]) for st in stats if st.get("service_max") is not None]
    out["service_max"] = max(maxes) if maxes else None
    per_world: dict[str, list[float]] = {}
    for ep, st in zip(episodes, stats, strict=True):
        v = st.get("service_mean")
        if v is not None and not (isinstance(v, float) and math.isnan(v)):
            per_world.setdefault(ep.world, []).append(float(v))
    if per_world:
        ci = bootstrap_ci(np.array([np.mean(v) for _, v in sorted(per_world.items())]), n_boot=n_boot)
        out.update(service_mean=ci.mean, service_mean_low=ci.low, service_mean_high=ci.high,
                   service_worlds=len(per_world))
    else:
        out.update(service_mean=None, service_mean_low=None, service_mean_high=None, service_worlds=0)
    return out


# ----------------------------------------------------------------------- columns


def _csv_value(x: Any) -> Any:
    """table.csv cells: floats rounded to 4 decimals (NaN and None empty), a setting by its key."""
    if isinstance(x, Setting):
        return x.key()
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


def _mean_cell(r: ReportRow) -> str:
    col = " (static)" if r.column == "static" else ""
    n = f" (n={r.worlds})" if r.partial else ""  # a mean over fewer worlds never stands bare
    trials = f" (trials: {' / '.join(f'{m:.2f}' for m in r.trial_means)})" if len(r.trial_means) > 1 else ""
    return _ci(r.mean, r.ci_low, r.ci_high) + col + n + trials


def _field(name: str, fmt: Callable[[Any], str] = str) -> Callable[[ReportRow], str]:
    """The cell of a row's field ``name``, formatted by ``fmt``."""
    return lambda r: fmt(getattr(r, name))


def _per_episode(name: str) -> Callable[[ReportRow], str]:
    return _field(name, lambda x: _num(x, 1))


def _service(r: ReportRow) -> str:
    if r.service_mean is None or r.service_mean_low is None or r.service_mean_high is None:
        return "-"
    return _ci(r.service_mean, r.service_mean_low, r.service_mean_high)


#: After a pipeline check's name (:attr:`ReportRow.pipeline_check`), whose gap and Optimal % are left empty.
PIPELINE_MARK = " (pipeline check)"


def _strategy_cell(r: ReportRow) -> str:
    return r.strategy + (PIPELINE_MARK if r.pipeline_check else "")


def _unless_check(cell: Callable[[ReportRow], str]) -> Callable[[ReportRow], str]:
    """``cell``, empty for a pipeline check (a stand-in's gap says nothing about the model it stands in for)."""
    return lambda r: "" if r.pipeline_check else cell(r)


def _everywhere(_setting: Setting) -> bool:
    return True


def _negotiate(setting: Setting) -> bool:
    return setting.negotiate


def _llm_navigation(setting: Setting) -> bool:
    return setting.navigation == "llm"


def _dynamic(setting: Setting) -> bool:
    return setting.dynamic


@dataclass(frozen=True)
class Column:
    """One column of the report's table: report.md and report.html show ``header`` with ``cell`` of
    each row in the sections whose setting it ``applies`` to; table.csv has the row's ``csv`` fields
    (:class:`ReportRow` attributes) for every row. A column of table.csv only has no header."""

    #: The Markdown/HTML header (None: table.csv only).
    header: str | None
    #: The table.csv fields this column writes, in order (names of :class:`ReportRow` attributes).
    csv: tuple[str, ...]
    #: A row's cell under ``header``.
    cell: Callable[[ReportRow], str] | None = None
    #: Which settings' sections show the column (every one by default).
    applies: Callable[[Setting], bool] = _everywhere
    #: Its header in the plain-text table ``goalassign run`` prints (None: not there), and its cell
    #: there when that differs from ``cell``.
    text: str | None = None
    text_cell: Callable[[ReportRow], str] | None = None
    #: A column of words (left-aligned, wrapped in report.html); the others are numbers on one line.
    words: bool = False


#: The report's columns, in order: the table's, the plain-text table's and table.csv's (all of them in
#: every CSV row). A new column is one entry here.
COLUMNS: tuple[Column, ...] = (
    Column("Strategy", ("strategy", "name", "column"), _strategy_cell, text="Strategy", words=True),
    Column("Mean makespan [95% CI]", ("mean", "ci_low", "ci_high"), _mean_cell, text="Mean makespan [95% CI]"),
    Column("Gap to Optimal [95% CI]", ("gap", "gap_low", "gap_high"),
           _unless_check(lambda r: _ci(r.gap, r.gap_low, r.gap_high)),
           text="Gap to Optimal", text_cell=_unless_check(_field("gap", _num))),
    Column("Optimal %", ("optimal_pct", "optimal_same_worlds"),
           _unless_check(_field("optimal_pct", lambda x: _num(x, 0)))),
    Column("Failures", ("failures",), _field("failures"), text="Failures"),
    Column("Collisions", ("collisions",), _field("collisions")),
    Column("LLM calls", ("calls",), _field("calls", _int)),
    Column("Tokens", ("tokens",), _field("tokens", _int)),
    Column("Cost (USD)", ("cost_usd",), _field("cost_usd", lambda x: "-" if x is None else f"{x:.4f}")),
    Column("Paper", ("paper", "paper_row"), _field("paper", _num), text="Paper"),
    Column("Model used", ("model",), _field("model"), text="Model used", words=True),
    Column("Worlds", ("worlds", "episodes"), _field("worlds")),
    Column(None, ("setting",)),
    Column("Messages / episode", ("messages",), _per_episode("messages"), _negotiate),
    Column("Message tokens / episode", ("message_tokens",), _per_episode("message_tokens"), _negotiate),
    Column("Invalid moves / episode", ("invalid_moves",), _per_episode("invalid_moves"), _llm_navigation),
    Column("Navigation calls / episode", ("nav_calls",), _per_episode("nav_calls"), _llm_navigation),
    Column("Goals served / episode", ("goals_served", "goals_total"), served_text, _dynamic),
    Column("Service time mean [95% CI]", ("service_mean", "service_mean_low", "service_mean_high"), _service,
           _dynamic),
    Column("Service time max", ("service_max",), _field("service_max", lambda x: "-" if x is None else str(x)),
           _dynamic),
    Column("Throughput / 100 steps", ("throughput_100",), _field("throughput_100", _num), _dynamic),
)



@dataclass(frozen=True)
class LifelongColumn:
    """One column of the "Lifelong task pools" table: ``header`` over each row's ``cell`` (report.md,
    report.html, the plain-text table) and the row's ``csv`` fields in lifelong.csv."""

    header: str
    csv: tuple[str, ...]
    cell: Callable[[LifelongRow], str]
    words: bool = False


def _pool_field(name: str, fmt: Callable[[Any], str] = str) -> Callable[[LifelongRow], str]:
    return lambda r: fmt(getattr(r, name))


def _opt_int(x: int | None) -> str:
    return "-" if x is None else str(x)


#: The "Lifelong task pools" table's columns, in order (lifelong.csv's too). A new column is one entry here.
LIFELONG_COLUMNS: tuple[LifelongColumn, ...] = (
    LifelongColumn("Strategy", ("strategy",), _pool_field("strategy"), words=True),
    LifelongColumn("World", ("world", "problem"), _pool_field("world"), words=True),
    LifelongColumn("Execution", ("execution",), _pool_field("execution")),
    LifelongColumn("Robots", ("robots",), _pool_field("robots", lambda x: f"{x:,}")),
    LifelongColumn("Pool", ("pool",), _pool_field("pool", lambda x: f"{x:,}")),
    LifelongColumn("Horizon", ("horizon",), _pool_field("horizon", lambda x: f"{x:,}")),
    LifelongColumn("Tasks finished", ("tasks_finished",), _pool_field("tasks_finished", lambda x: f"{x:,.1f}")),
    LifelongColumn("Throughput (tasks / step)", ("throughput",), _pool_field("throughput", lambda x: _num(x, 3))),
    LifelongColumn("Service mean", ("service_mean",), _pool_field("service_mean", lambda x: _num(x, 1))),
    LifelongColumn("Service max", ("service_max",), _pool_field("service_max", _opt_int)),
    LifelongColumn("Idle agent-steps", ("idle_agent_steps",), _pool_field("idle_agent_steps", _int)),
    LifelongColumn("Reassignments", ("reassignments",), _pool_field("reassignments", _int)),
    LifelongColumn("Conflicts", ("conflicts", "collisions"), _pool_field("conflicts", _int)),
    LifelongColumn("Step ms mean (wall-clock)", ("step_ms_mean",), _pool_field("step_ms_mean", lambda x: _num(x, 1))),
    LifelongColumn("Step ms max (wall-clock)", ("step_ms_max",), _pool_field("step_ms_max", lambda x: _num(x, 1))),
    LifelongColumn("Trials", ("episodes",), _pool_field("episodes")),
)
#: What the lifelong table says above it.
LIFELONG_LEGEND = ("One row per strategy and task-pool world (a LoRR problem at one team size), trials averaged: "
                   "tasks finished within the horizon, throughput (tasks finished / horizon), service time (steps "
                   "from a task's reveal to its finish), agent-steps without a task, reassignments before pickup, "
                   "conflicts found by the per-step check (vertex, swap, illegal move: 0 under pibt). Step times "
                   "are wall-clock milliseconds on the machine that ran the episodes, not a portable measure.")


def _columns_csv(names: Sequence[str], rows: Sequence[Any]) -> str:
    """A CSV of the ``names`` attributes of each row (floats to 4 decimals, :func:`_csv_value`)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(names)
    for r in rows:
        w.writerow([_csv_value(getattr(r, f)) for f in names])
    return buf.getvalue()


def lifelong_csv(rows: Sequence[LifelongRow]) -> str:
    """lifelong.csv: every :data:`LIFELONG_COLUMNS` field of each row (floats to 4 decimals)."""
    return _columns_csv([f for c in LIFELONG_COLUMNS for f in c.csv], rows)


def lifelong_text(rows: Sequence[LifelongRow]) -> str:
    """The lifelong table as plain aligned text (after the makespan table in ``goalassign run``'s output)."""
    heads = [c.header for c in LIFELONG_COLUMNS]
    body = [[c.cell(r) for c in LIFELONG_COLUMNS] for r in rows]
    widths = [max(len(x[i]) for x in [heads, *body]) for i in range(len(heads))]
    lines = ["  ".join(h.ljust(w) for h, w in zip(heads, widths, strict=True)).rstrip(),
             "  ".join("-" * w for w in widths)]
    lines += ["  ".join(x.ljust(w) for x, w in zip(row, widths, strict=True)).rstrip() for row in body]
    return "== Lifelong task pools ==\n" + "\n".join(lines)


def _base(c: Column) -> bool:
    return c.header is not None and c.applies is _everywhere


#: The columns every section shows (those of the paper's setting).
BASE_COLUMNS = tuple(c for c in COLUMNS if _base(c))
HEADERS = tuple(c.header or "" for c in BASE_COLUMNS)
#: table.csv's columns: those of :data:`BASE_COLUMNS`, then the row's setting (:meth:`Setting.key`) and the
#: setting-specific numbers (means per episode; ``service_mean`` over worlds with its 95% CI,
#: ``service_max`` the largest of any episode), empty where a row has no such stats.
TABLE_FIELDS = tuple(f for c in BASE_COLUMNS for f in c.csv)
SETTING_FIELDS = tuple(f for c in COLUMNS if not _base(c) for f in c.csv)
#: The plain-text table's headers (:func:`text_table`).
TEXT_HEADERS = tuple(c.text for c in COLUMNS if c.text is not None)


def columns_for(setting: Setting) -> list[Column]:
    """The columns a setting's section shows, in order."""
    return [c for c in COLUMNS if c.header is not None and c.applies(setting)]


def _cells(r: ReportRow, columns: Sequence[Column], *, text: bool = False) -> list[str]:
    """A row's cells in ``columns`` (``text``: as the plain-text table shows them)."""
    out = []
    for c in columns:
        cell = (c.text_cell if text else None) or c.cell
        out.append(cell(r) if cell is not None else "")
    return out


def table_cells(r: ReportRow | Mapping[str, Any]) -> list[str]:
    """A row's cells under :data:`HEADERS` (a mapping with :class:`ReportRow`'s field names also does)."""
    return _cells(as_row(r), [c for c in COLUMNS if _base(c)])


def section_headers(setting: Setting) -> list[str]:
    """A section's column headers (:func:`columns_for`)."""
    return [c.header or "" for c in columns_for(setting)]


def section_cells(r: ReportRow, setting: Setting) -> list[str]:
    """A row's cells in its section (:func:`section_headers`)."""
    return _cells(r, columns_for(setting))


def section_note(setting: Setting, rows: list[ReportRow]) -> str:
    """What a (non-paper) section's rows are compared with."""
    refs = [r.strategy for r in rows if r.policy in ("optimal", "greedy")]
    ref = f" References in this setting: {', '.join(refs)}." if refs and len(refs) < len(rows) else ""
    return (f"Compare these rows only with each other.{ref} The gap column is paired with each world's "
            "optimal makespan under full information, and no paper number stands beside these rows.")


def text_table(rows: list[ReportRow]) -> str:
    """The table as plain aligned text (what ``goalassign run`` prints at its end), one block per
    setting when there are several."""
    groups = group_by_setting(rows)
    text = (_text_block(rows, groups[0][0] if groups else Setting()) if len(groups) <= 1 else
            "\n\n".join(f"== {setting.label()} ==\n" + _text_block(group, setting) for setting, group in groups))
    if any(r.pipeline_check for r in rows):
        text += "\n" + PIPELINE_NOTE
    return text


def _text_block(rows: list[ReportRow], setting: Setting) -> str:
    cols = [c for c in COLUMNS if c.text is not None and c.applies(setting)]
    heads = [c.text or "" for c in cols]
    body = [_cells(r, cols, text=True) for r in rows]
    widths = [max(len(x[i]) for x in [heads, *body]) for i in range(len(heads))]
    lines = ["  ".join(h.ljust(w) for h, w in zip(heads, widths, strict=True)).rstrip()]
    lines.append("  ".join("-" * w for w in widths))
    lines += ["  ".join(x.ljust(w) for x, w in zip(row, widths, strict=True)).rstrip() for row in body]
    return "\n".join(lines)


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


def _notes(rows: list[ReportRow], store: Any) -> list[str]:
    notes = []
    n_worlds = len(store.worlds())
    for r in rows:
        if r.skipped:
            notes.append(f"{r.strategy}: {r.note or 'skipped'}")
            continue
        parts = []
        if r.note:
            parts.append(r.note)
        if r.worlds < n_worlds and r.pipeline_check:
            parts.append(f"ran on {r.worlds} of {n_worlds} worlds")
        elif r.worlds < n_worlds:
            parts.append(f"ran on {r.worlds} of {n_worlds} worlds; its Optimal mean on those worlds is "
                         f"{_num(r.optimal_same_worlds)} (the gap column is paired and comparable)")
        if parts:
            notes.append(f"{r.strategy}: " + "; ".join(parts))
    pending: dict[str, list[dict[str, Any]]] = {}
    for err in store.errors(pending=True):
        pending.setdefault(err["strategy"], []).append(err)
    for name, errs in pending.items():
        notes.append(f"{name}: {len(errs)} episode(s) ended in an error and have no result (not counted; run "
                     f"the experiment again to retry them); first: {errs[0]['world']}: {errs[0]['error']}")
    if any(r.pipeline_check and not r.skipped for r in rows):
        notes.append(PIPELINE_NOTE)
    return notes


#: The footnote of a report with pipeline checks.
PIPELINE_NOTE = ("Rows marked (pipeline check) ran a stand-in model in place of the one they name (see Model "
                 "used): they check that the pipeline runs, not what the named model does. Their Gap to Optimal "
                 "and Optimal % cells are left empty and they are left out of the gap figures; a paper value "
                 "beside them is for reference only.")


#: The table's legend (report.md and report.html).
LEGEND = ("Mean makespan over worlds on the column the paper scored the strategy on "
          "(static: the max BFS distance of the t=0 assignment, as the paper scored Optimal and Random; "
          "otherwise the simulated makespan), with a 95% percentile-bootstrap CI; trials of a world are "
          "averaged first. Gap: paired, per world, minus that world's optimal makespan. Optimal %: share "
          "of episodes at the optimum. Failures count runs that hit the step limit (counted as the limit). "
          "Paper: Table I of the paper (100 worlds).")
#: What a sectioned report says above its sections.
GROUPING = ("Rows are grouped by setting (information, protocol, world, navigation): compare rows only "
            "within a section. Per-episode columns are means over episodes.")
#: report.md's image alt text per figure file.
MD_ALTS = {FIG_BY_AGENTS: "gap by agents", FIG_DISTRIBUTION: "gap distribution",
           FIG_VIEW_RADIUS: "makespan against view radius", FIG_ROUNDS: "makespan against rounds",
           FIG_SERVICE: "service time", FIG_LIFELONG: "throughput against team size"}


@dataclass(frozen=True)
class ReportInputs:
    """What the report documents read from the store (plus any extra rows)."""

    #: :func:`compute_table`'s rows, then the extra rows (skipped rows included).
    rows: list[ReportRow]
    #: Provenance lines (:func:`_meta_lines`) and notes (:func:`_notes`).
    meta: list[str]
    notes: list[str]
    #: The experiment file's title and description (a default title when it has none).
    title: str
    description: str
    #: Worlds in the store and the largest grid size among them.
    n_worlds: int
    size: int
    #: The "Lifelong task pools" table's rows (:func:`compute_lifelong`) and each problem's line of the rules
    #: not modelled.
    lifelong: list[LifelongRow] = field(default_factory=list)
    pool_notes: list[str] = field(default_factory=list)

    @property
    def makespan_table(self) -> bool:
        """Whether the report has its makespan table (not when every strategy ran task pools)."""
        return bool(self.rows) or not self.lifelong


@dataclass(frozen=True)
class ReportLayout:
    """Where the rows go: one table, or one section per setting, and the rows of the gap figures."""

    #: The rows not skipped.
    shown: list[ReportRow]
    #: The tables in order: (setting, its rows); a single paper-setting table when not sectioned.
    sections: list[tuple[Setting, list[ReportRow]]]
    #: One section per setting (several settings, or one that is not the paper's).
    sectioned: bool
    #: The rows the gap figures put side by side (only one setting's) and what their captions add.
    gap_rows: list[ReportRow]
    gap_note: str


def read_inputs(out: Path, *, n_boot: int,
                extra_rows: Sequence[ReportRow | Mapping[str, Any]] | None) -> ReportInputs:
    """Read the rows, provenance and notes, title and world counts of the store in ``out``."""
    from .experiment.store import Store

    with Store(out, create=False, readonly=True) as store:
        rows = compute_table(store, n_boot=n_boot) + as_rows(extra_rows or [])
        lifelong = compute_lifelong(store)
        pool_notes = _pool_notes(store, lifelong)
        meta = _meta_lines(store)
        notes = _notes(rows, store)
        runs = store.runs()
        worlds = store.worlds()
    title = "goalassign experiment report"
    description = ""
    if runs and runs[-1].get("experiment"):
        exp = json.loads(runs[-1]["experiment"])
        title = exp.get("title") or title
        description = exp.get("description") or ""
    return ReportInputs(rows=rows, meta=meta, notes=notes, title=title, description=description,
                        n_worlds=len(worlds), size=max((int(w["size"] or 0) for w in worlds), default=0),
                        lifelong=lifelong, pool_notes=pool_notes)


def layout(rows: list[ReportRow]) -> ReportLayout:
    """Group the rows not skipped by setting."""
    shown = [r for r in rows if not r.skipped]
    groups = group_by_setting(shown)
    # One table, as always, when every row is in the paper's setting; else one section per setting.
    sectioned = len(groups) > 1 or (bool(groups) and not groups[0][0].paper)
    # The gap figures put rows side by side: only the rows of one setting (the paper's when present).
    gap_rows = groups[0][1] if sectioned else shown
    gap_note = ""
    if sectioned:
        first = groups[0][0]
        gap_note = " (the paper's setting only)" if first.paper else f" (setting: {first.label()} only)"
    return ReportLayout(shown=shown, sections=groups if sectioned else [(Setting(), shown)],
                        sectioned=sectioned, gap_rows=gap_rows, gap_note=gap_note)


def render_figures(lay: ReportLayout, size: int,
                   lifelong: Sequence[LifelongRow] = ()) -> tuple[dict[str, bytes], dict[str, str]]:
    """The report's PNG figures by file name, and their captions: the two gap figures (unless every strategy
    ran task pools), the view radius, negotiation rounds and service time figures when there are rows to
    draw, and throughput against team size when a task-pool problem ran at two or more team sizes."""
    figs: dict[str, bytes] = {}
    alts: dict[str, str] = {}
    if lay.shown or not lifelong:
        figs = {FIG_BY_AGENTS: fig_gap_by_agents(lay.gap_rows), FIG_DISTRIBUTION: fig_gap_distribution(lay.gap_rows)}
        alts = {FIG_BY_AGENTS: "Mean steps above Optimal by number of agents" + lay.gap_note,
                FIG_DISTRIBUTION: "Distribution of the gap to Optimal" + lay.gap_note}
    if has_team_sizes(lifelong):
        figs[FIG_LIFELONG] = fig_lifelong_throughput(lifelong)
        alts[FIG_LIFELONG] = "Lifelong task pools: throughput against team size"
    shown = lay.shown
    if has_view_rows(shown):
        figs[FIG_VIEW_RADIUS] = fig_view_radius(shown, size)
        alts[FIG_VIEW_RADIUS] = "Makespan against view radius"
    if has_round_rows(shown):
        figs[FIG_ROUNDS] = fig_negotiation_rounds(shown)
        alts[FIG_ROUNDS] = "Makespan and messages against negotiation rounds"
    if has_service_rows(shown):
        figs[FIG_SERVICE] = fig_service_time(shown)
        alts[FIG_SERVICE] = "Mean service time per goal in the dynamic settings"
    return figs, alts


def table_csv(rows: list[ReportRow]) -> str:
    """table.csv: every :class:`Column`'s ``csv`` fields of each row, unrounded but to 4 decimals."""
    return _columns_csv([f for c in COLUMNS for f in c.csv], rows)


def markdown_report(inp: ReportInputs, lay: ReportLayout, captions: Mapping[str, str]) -> str:
    """report.md: title, legend, the table (or one per setting), notes, figures by file name, provenance."""
    md = [f"# {inp.title}", ""]
    if inp.description:
        md += [inp.description.strip(), ""]
    if inp.makespan_table:
        md += [f"{inp.n_worlds} worlds. " + LEGEND, ""]
    if lay.sectioned:
        md += [GROUPING, ""]
    for setting, group in lay.sections if inp.makespan_table else ():
        if lay.sectioned:
            md += [f"## Setting: {setting.label()}", ""]
            if not setting.paper:
                md += [section_note(setting, group), ""]
        hs = section_headers(setting)
        md.append("| " + " | ".join(hs) + " |")
        md.append("|" + "|".join("---" for _ in hs) + "|")
        for r in group:
            md.append("| " + " | ".join(c.replace("|", "/") for c in section_cells(r, setting)) + " |")
        md.append("")
    if inp.lifelong:
        md += ["## Lifelong task pools", "", LIFELONG_LEGEND, ""]
        md.append("| " + " | ".join(c.header for c in LIFELONG_COLUMNS) + " |")
        md.append("|" + "|".join("---" for _ in LIFELONG_COLUMNS) + "|")
        for lr in inp.lifelong:
            md.append("| " + " | ".join(c.cell(lr).replace("|", "/") for c in LIFELONG_COLUMNS) + " |")
        md.append("")
        md += [f"- {n}" for n in inp.pool_notes] + ([""] if inp.pool_notes else [])
    if inp.notes:
        md += ["## Notes", ""] + [f"- {n}" for n in inp.notes] + [""]
    for name, alt in captions.items():
        md += [f"## {alt}", "", f"![{MD_ALTS[name]}]({name})", ""]
    if inp.meta:
        md += ["## Provenance", ""] + [f"- {m}" for m in inp.meta] + [""]
    return "\n".join(md)


def _html_table(n: int, setting: Setting, group: list[ReportRow], sectioned: bool) -> str:
    """The ``n``-th table of report.html (the first has id ``table1``), in its section when sectioned."""
    e = html.escape
    trs = []
    cols = columns_for(setting)
    kind = [' class="words"' if c.words else "" for c in cols]
    for r in group:
        tds = "".join(f"<td{k}>{e(c)}</td>" for k, c in zip(kind, _cells(r, cols), strict=True))
        trs.append(f'<tr data-strategy="{e(r.name or r.strategy)}">{tds}</tr>')
    ident = ' id="table1"' if n == 0 else ""
    attrs = f'{ident} class="setting" data-setting="{e(setting.key())}"' if sectioned else ident
    heads = "".join(f"<th{k}>{e(c.header or '')}</th>" for k, c in zip(kind, cols, strict=True))
    # A table wider than the page scrolls inside its own box, never the page.
    table = (f'<div class="scroll"><table{attrs}><thead><tr>{heads}</tr></thead>\n'
             f'<tbody>{"".join(trs)}</tbody></table></div>')
    if sectioned:  # a section per setting
        note = "" if setting.paper else f'<p class="legend">{e(section_note(setting, group))}</p>'
        table = (f'<section id="{e(setting.anchor())}"><h2>Setting: {e(setting.label())}</h2>{note}'
                 f'{table}</section>')
    return table


def _setting_figures(figs: Mapping[str, bytes]) -> list[str]:
    """The figures beyond the two gap figures (they get an id and a link in the contents)."""
    return [name for name in figs if name not in (FIG_BY_AGENTS, FIG_DISTRIBUTION)]


def _html_figures(figs: Mapping[str, bytes], captions: Mapping[str, str]) -> str:
    """The figures as ``<figure>`` elements with the PNG embedded as a base64 data URI."""
    e = html.escape
    new_figs = _setting_figures(figs)
    return "".join(
        f'<figure{_fig_id(name) if name in new_figs else ""}><img alt="{e(captions[name])}" '
        f'src="data:image/png;base64,{base64.b64encode(data).decode()}">'
        f"<figcaption>{e(captions[name])}</figcaption></figure>"
        for name, data in figs.items())


def _html_toc(lay: ReportLayout, figs: Mapping[str, bytes], captions: Mapping[str, str]) -> str:
    """A sectioned report's contents: the grouping note, links to each section and setting figure."""
    if not lay.sectioned:
        return ""
    e = html.escape
    links = [f'<a href="#{e(st.anchor())}">{e(st.label())}</a>' for st, _ in lay.sections]
    links += [f'<a href="#{Path(name).stem}">{e(captions[name])}</a>' for name in _setting_figures(figs)]
    toc = '<ul class="toc">' + "".join(f"<li>{x}</li>" for x in links) + "</ul>"
    return f'<p class="legend">{e(GROUPING)}</p>{toc}'


def _html_lifelong(inp: ReportInputs) -> str:
    """report.html's "Lifelong task pools" section ("" without task-pool rows)."""
    if not inp.lifelong:
        return ""
    e = html.escape
    kind = [' class="words"' if c.words else "" for c in LIFELONG_COLUMNS]
    heads = "".join(f"<th{k}>{e(c.header)}</th>" for k, c in zip(kind, LIFELONG_COLUMNS, strict=True))
    trs = "".join(f'<tr data-strategy="{e(r.strategy)}" data-world="{e(r.world)}">'
                  + "".join(f"<td{k}>{e(c.cell(r))}</td>" for k, c in zip(kind, LIFELONG_COLUMNS, strict=True))
                  + "</tr>" for r in inp.lifelong)
    notes = "".join(f"<li>{e(n)}</li>" for n in inp.pool_notes)
    return (f'<section id="lifelong"><h2>Lifelong task pools</h2><p class="legend">{e(LIFELONG_LEGEND)}</p>'
            f'<div class="scroll"><table id="lifelong-table"><thead><tr>{heads}</tr></thead>\n<tbody>{trs}</tbody>'
            f'</table></div>{"<ul>" + notes + "</ul>" if notes else ""}</section>')


def html_report(inp: ReportInputs, lay: ReportLayout, figs: Mapping[str, bytes],
                captions: Mapping[str, str]) -> str:
    """report.html, self-contained: the same content as report.md with the figures embedded."""
    e = html.escape
    tables = "".join(_html_table(n, setting, group, lay.sectioned) for n, (setting, group) in enumerate(lay.sections)
                     if inp.makespan_table) + _html_lifelong(inp)
    legend = f'<p class="legend">{inp.n_worlds} worlds. {e(LEGEND)}</p>' if inp.makespan_table else ""
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{e(inp.title)}</title>
<style>
body{{font-family:system-ui,-apple-system,Segoe UI,Helvetica,Arial,sans-serif;margin:2em auto;max-width:1150px;color:#222}}
table{{border-collapse:collapse;font-size:12px;margin:1em 0}}
th,td{{border:1px solid #ccc;padding:3px 5px;text-align:right}} td{{white-space:nowrap}} th{{background:#f0f0f0}}
td.words,th.words{{text-align:left;white-space:normal;min-width:110px;max-width:230px}} .scroll{{overflow-x:auto;max-width:100%}}
tr:nth-child(even) td{{background:#fafafa}} figure{{margin:1.5em 0}} img{{max-width:100%}}
.legend{{font-size:13px;color:#555}} ul{{font-size:14px}}
</style></head><body>
<h1>{e(inp.title)}</h1>
{f"<p>{e(inp.description)}</p>" if inp.description else ""}
{legend}
{_html_toc(lay, figs, captions)}{tables}
{"<h2>Notes</h2><ul>" + "".join(f"<li>{e(n)}</li>" for n in inp.notes) + "</ul>" if inp.notes else ""}
<h2>Figures</h2>{_html_figures(figs, captions)}
{"<h2>Provenance</h2><ul>" + "".join(f"<li>{e(m)}</li>" for m in inp.meta) + "</ul>" if inp.meta else ""}
</body></html>
"""


def write_report(outdir: str | Path, *, n_boot: int = 10_000,
                 extra_rows: Sequence[ReportRow | Mapping[str, Any]] | None = None) -> dict[str, Any]:
    """Write the report files into ``outdir``; returns their paths (keys md, html, csv, figures), the
    plain-text table (text) and every row (rows).

    ``extra_rows`` (:class:`ReportRow` or mappings with its field names, e.g. a human study's rows from
    :func:`goalassign.study.scoring.study_rows`) are appended to the store's rows.
    """
    out = Path(outdir)
    inp = read_inputs(out, n_boot=n_boot, extra_rows=extra_rows)
    lay = layout(inp.rows)
    figs, captions = render_figures(lay, inp.size, inp.lifelong)
    fig_paths = [write_atomic(out / name, data) for name, data in figs.items()]
    write_atomic(out / "table.csv", table_csv(lay.shown).encode())
    write_atomic(out / "report.md", markdown_report(inp, lay, captions).encode())
    write_atomic(out / "report.html", html_report(inp, lay, figs, captions).encode())
    paths: dict[str, Any] = {"md": out / "report.md", "html": out / "report.html", "csv": out / "table.csv",
                             "text": text_table(lay.shown), "figures": fig_paths, "rows": inp.rows}
    if inp.lifelong:
        paths["lifelong_csv"] = write_atomic(out / LIFELONG_CSV, lifelong_csv(inp.lifelong).encode())
        text = lifelong_text(inp.lifelong)
        paths["text"] = text if not inp.rows else paths["text"] + "\n\n" + text
        paths["lifelong"] = inp.lifelong
    return paths


#: The lifelong table's CSV, beside table.csv (only when the store has task-pool rows).
LIFELONG_CSV = "lifelong.csv"


def _fig_id(name: str) -> str:
    """The ``id`` attribute of a setting figure's ``<figure>`` (its file stem, the contents' anchor)."""
    return f' id="{Path(name).stem}"'
