"""Report rows by setting: the conditions a row ran under, and its rows grouped by them.

A :class:`Setting` is what must be the same for two rows to be compared (information, protocol, world,
navigation); :func:`setting_of` reads it from a strategy's options and its episodes' stats, and
:func:`group_by_setting` orders a report's rows into one group per setting, the paper's first.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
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


def group_by_setting(rows: list[dict[str, Any]]) -> list[tuple[Setting, list[dict[str, Any]]]]:
    """The rows by setting: the paper's first, then in the order a setting's first row appears."""
    groups: dict[Setting, list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault(r.get("setting") or Setting(), []).append(r)
    return sorted(groups.items(), key=lambda kv: not kv[0].paper)


def served_text(r: dict[str, Any]) -> str:
    """A dynamic-setting row's goals served per episode, e.g. "12.5 of 14.0" ("-" without the stat)."""
    if r.get("goals_served") is None:
        return "-"
    total = r.get("goals_total")
    return f"{r['goals_served']:.1f}" + ("" if total is None else f" of {total:.1f}")
