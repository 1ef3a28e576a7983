"""Report rows and their settings: the typed row, the conditions it ran under, and rows grouped by them.

A :class:`ReportRow` is one line of the report's table (a strategy's numbers, or a human study's row);
:func:`as_row` makes one from a mapping with its field names (the form a human study's rows come in).
A :class:`Setting` is what must be the same for two rows to be compared (information, protocol, world,
navigation); :func:`setting_of` reads it from a strategy's options and its episodes' stats, and
:func:`group_by_setting` orders a report's rows into one group per setting, the paper's first.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field, fields
from typing import Any

from .spec import StrategySpec
from .vocab import Navigation


@dataclass(frozen=True)
class Setting:
    """The conditions a row ran under; rows are compared only within one setting.

    The default is the paper's: full information, one ranking round (or two-round, the paper's own
    variant), a static world and BFS navigation. Execution, ranking mode and ranking method are not
    part of it: they are what a row varies within a setting.
    """

    #: Partial observability: the view radius (None: full information).
    view_radius: int | None = None
    #: With a view radius: every goal known from the start.
    goals_known: bool = False
    #: Protocol negotiate: rounds of messages before each ranking step (None: no messages).
    rounds: int | None = None
    #: A task stream added to each world (StrategySpec ``stream_goals`` / ``stream_rate``).
    stream_goals: int | None = None
    stream_rate: float | None = None
    #: Worlds with events (an episode applied at least one; not counted when a stream is set).
    events: bool = False
    #: Who picks the moves: BFS (the paper) or the model.
    navigation: Navigation = "bfs"

    @property
    def paper(self) -> bool:
        """The paper's own setting (the only one whose rows stand beside a paper number)."""
        return self == Setting()

    @property
    def dynamic(self) -> bool:
        return self.events or self.stream_goals is not None or self.stream_rate is not None

    @property
    def negotiate(self) -> bool:
        return self.rounds is not None

    def key(self) -> str:
        """A short stable identifier: ``paper`` or e.g. ``view_radius=3;goals_known``, ``rounds=3``,
        ``stream_goals=20;stream_rate=0.5``, ``events``, ``navigation=llm`` (joined by ``;``)."""
        parts = []
        if self.view_radius is not None:
            parts.append(f"view_radius={self.view_radius}")
            if self.goals_known:
                parts.append("goals_known")
        if self.rounds is not None:
            parts.append(f"rounds={self.rounds}")
        if self.stream_goals is not None:
            parts.append(f"stream_goals={self.stream_goals}")
        if self.stream_rate is not None:
            parts.append(f"stream_rate={self.stream_rate:g}")
        if self.events:
            parts.append("events")
        if self.navigation != "bfs":
            parts.append(f"navigation={self.navigation}")
        return ";".join(parts) or "paper"

    def label(self) -> str:
        """The section title, e.g. "View radius 3, goals known; negotiate, 3 rounds"."""
        if self.paper:
            return "The paper's setting: full information, one round, static world, BFS moves"
        parts = []
        if self.view_radius is not None:
            parts.append(f"view radius {self.view_radius}" + (", goals known" if self.goals_known else ""))
        else:
            parts.append("full information")
        if self.rounds is not None:
            parts.append(f"negotiate, {self.rounds} round{'' if self.rounds == 1 else 's'}")
        if self.stream_goals is not None or self.stream_rate is not None:
            bits = [f"{self.stream_goals} goals" if self.stream_goals is not None else "",
                    f"rate {self.stream_rate:g} per step" if self.stream_rate is not None else ""]
            parts.append("task stream (" + ", ".join(b for b in bits if b) + ")")
        if self.events:
            parts.append("dynamic world (events)")
        if self.navigation != "bfs":
            parts.append(f"{self.navigation.upper()} navigation")
        text = "; ".join(parts)
        return text[0].upper() + text[1:]

    def anchor(self) -> str:
        """An HTML id for the section."""
        return "setting-" + "".join(ch if ch.isalnum() else "-" for ch in self.key())


def setting_of(spec: StrategySpec | None, stats: Iterable[Mapping[str, Any]] = ()) -> Setting:
    """The setting of a row: from its strategy's options, plus its episodes' ``stats`` for worlds with
    events (``events`` > 0 in any episode). ``spec`` None (a row without a strategy, e.g. a human study's)
    is the paper's setting unless its stats say otherwise."""
    stream_goals = getattr(spec, "stream_goals", None)
    stream_rate = getattr(spec, "stream_rate", None)
    stream = stream_goals is not None or stream_rate is not None
    events = not stream and any(float(st.get("events") or 0) > 0 for st in stats)
    if spec is None:
        return Setting(events=events)
    view = spec.view_radius
    return Setting(
        view_radius=view,
        goals_known=bool(spec.goals_known) if view is not None else False,
        rounds=spec.resolved_negotiation()[0] if spec.protocol == "negotiate" else None,
        stream_goals=None if stream_goals is None else int(stream_goals),
        stream_rate=None if stream_rate is None else float(stream_rate),
        events=events,
        navigation=getattr(spec, "navigation", None) or "bfs",
    )


@dataclass(frozen=True)
class ReportRow:
    """One row of the report's table: a strategy's numbers over its worlds (or a human study's row).

    Means and CIs are over worlds (trials of a world averaged first); the gap is paired with each
    world's optimal makespan. NaN where a number is undefined (no episode, no optimal makespan),
    None where a row has no such stat (no LLM calls, no messages, a static world).
    """

    #: The name every output shows (:func:`goalassign.report.row_label`: a stand-in and a partial
    #: world count say so).
    strategy: str
    #: The column it is scored on (:mod:`goalassign.scoring`): static, reference or executed.
    column: str
    mean: float
    ci_low: float
    ci_high: float
    gap: float
    gap_low: float
    gap_high: float
    #: Share of episodes at the optimum (percent), and the Optimal mean on this row's worlds.
    optimal_pct: float
    optimal_same_worlds: float
    failures: int
    collisions: int
    worlds: int
    episodes: int
    #: The name the experiment file gave (empty for a row without a stored strategy).
    name: str = ""
    #: LLM answers (fresh or cached), prompt plus completion tokens and cost, None without LLM calls.
    calls: float | None = None
    tokens: float | None = None
    cost_usd: float | None = None
    #: The paper's Table I value and its key (:data:`goalassign.scoring.PAPER`), None beside other rows.
    paper: float | None = None
    paper_row: str | None = None
    #: The model that actually ran ("-" for none).
    model: str = "-"
    note: str = ""
    skipped: bool = False
    #: A stand-in model ran in place of the one the row names.
    fallback: bool = False
    policy: str | None = None
    #: The row ran on fewer worlds than the most any row ran on.
    partial: bool = False
    #: The defined per-world gaps, whether each world's episode hit the step limit, the mean gap by
    #: number of agents.
    gaps: tuple[float, ...] = ()
    gap_failed: tuple[bool, ...] = ()
    gap_by_agents: Mapping[int, float] = field(default_factory=dict)
    #: The mean over worlds of each trial, in trial order, when the row ran more than one (the mean above
    #: pools them: a world's trials averaged first).
    trial_means: tuple[float, ...] = ()
    setting: Setting = Setting()
    #: The stored strategy's options (None for a row without one).
    options: Mapping[str, Any] | None = None
    #: Setting-specific means per episode (None where no episode has the stat).
    messages: float | None = None
    message_tokens: float | None = None
    invalid_moves: float | None = None
    nav_calls: float | None = None
    goals_served: float | None = None
    goals_total: float | None = None
    throughput_100: float | None = None
    #: The largest service time of any episode, and the mean over worlds with its 95% CI.
    service_max: int | None = None
    service_mean: float | None = None
    service_mean_low: float | None = None
    service_mean_high: float | None = None
    service_worlds: int = 0

    @property
    def pipeline_check(self) -> bool:
        """A stand-in model ran: the row checks that the pipeline runs, not what the named model does."""
        return self.fallback

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any]) -> ReportRow:
        """A row from a mapping with its field names (other keys are ignored, e.g. a study's
        ``participants``)."""
        names = {f.name for f in fields(cls)}
        kw = {k: v for k, v in data.items() if k in names}
        for key in ("gaps", "gap_failed"):
            if key in kw:
                kw[key] = tuple(kw[key] or ())
        if kw.get("setting") is None:
            kw.pop("setting", None)
        return cls(**kw)


def as_row(r: ReportRow | Mapping[str, Any]) -> ReportRow:
    """``r`` as a :class:`ReportRow` (a mapping is read by :meth:`ReportRow.from_mapping`)."""
    return r if isinstance(r, ReportRow) else ReportRow.from_mapping(r)


def as_rows(rows: Iterable[ReportRow | Mapping[str, Any]]) -> list[ReportRow]:
    """Each of ``rows`` as a :class:`ReportRow` (:func:`as_row`)."""
    return [as_row(r) for r in rows]


def group_by_setting(rows: Sequence[ReportRow]) -> list[tuple[Setting, list[ReportRow]]]:
    """The rows by setting: the paper's first, then in the order a setting's first row appears."""
    groups: dict[Setting, list[ReportRow]] = {}
    for r in rows:
        groups.setdefault(r.setting, []).append(r)
    return sorted(groups.items(), key=lambda kv: not kv[0].paper)


def served_text(r: ReportRow) -> str:
    """A dynamic-setting row's goals served per episode, e.g. "12.5 of 14.0" ("-" without the stat)."""
    if r.goals_served is None:
        return "-"
    total = r.goals_total
    return f"{r.goals_served:.1f}" + ("" if total is None else f" of {total:.1f}")


@dataclass(frozen=True)
class LifelongRow:
    """One row of the report's "Lifelong task pools" table: one strategy on one task-pool world (a LoRR
    problem at one team size), its trials averaged (``service_max`` and ``step_ms_max`` the largest of any
    trial). Step times are wall-clock milliseconds on the machine that ran the episodes."""

    strategy: str
    world: str
    #: The problem the world was made from (a LoRR problem file's stem; the world id otherwise), which the
    #: throughput-against-team-size figure draws one panel per.
    problem: str
    execution: str
    robots: int
    pool: int
    horizon: int
    episodes: int
    tasks_finished: float
    throughput: float
    service_mean: float | None
    service_max: int | None
    idle_agent_steps: float
    reassignments: float
    conflicts: float
    collisions: float
    step_ms_mean: float
    step_ms_max: float
