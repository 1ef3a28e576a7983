"""Which makespan a strategy is scored on, and the paper's numbers to put beside it.

Every episode records two makespans: the *executed* one (what the strategy's
execution produced) and the *static* one (the largest BFS distance of the
assignment resolved at t=0). The paper scored Optimal and Random statically
and Greedy and its LLM agents by the reference simulation. One rule, used by
``goalassign bench`` and by the experiment report alike:

* a strategy that is one of the paper's rows (:func:`paper_key`) is scored on
  the column the paper used for that row, unless its execution is not the one
  that column reads: Optimal walked by the simulation is not the paper's static
  Optimal row, and Greedy or an LLM row executed ``static`` is not the paper's
  simulated row. Such a strategy is scored on what it was asked to do, and no
  paper number stands beside it;
* any other strategy is scored statically when its execution is ``static``
  (given, or its policy's default, :data:`goalassign.vocab.POLICY_DEFAULTS`),
  and on the executed makespan otherwise.

The column is named ``static``, ``reference`` (a paper row scored by the
reference simulation) or ``executed``; every column but ``static`` reads the
executed makespan.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from .vocab import Column, policy_defaults

if TYPE_CHECKING:
    from .records import EpisodeRecord
    from .spec import StrategySpec

#: The paper's Table I: strategy key -> (column it was scored on, mean makespan over 100 worlds).
PAPER: dict[str, tuple[Column, float]] = {
    "optimal": ("static", 13.93),
    "llm-every-step-distances": ("reference", 15.12),
    "llm-once-distances": ("reference", 15.50),
    "llm-every-step-no-distances": ("reference", 17.67),
    "greedy": ("reference", 17.93),
    "random": ("static", 20.54),
    "llava-every-step": ("reference", 27.98),
}


@dataclass(frozen=True)
class Scoring:
    """How one strategy is scored: its column, and the paper row it stands beside (or None)."""

    column: Column
    paper_row: str | None

    @property
    def paper(self) -> float | None:
        """The paper's mean makespan of :attr:`paper_row`, if any."""
        return PAPER[self.paper_row][1] if self.paper_row else None

    @property
    def static(self) -> bool:
        return self.column == "static"

    def value(self, row: Mapping[str, Any] | EpisodeRecord) -> float:
        """An episode row's makespan on this column (static falls back to the executed makespan
        where the t=0 assignment has none: a goal unassigned or unreachable)."""
        return scored_value(row, self.column)


def paper_key(spec: StrategySpec) -> str | None:
    """Which paper row a strategy's settings correspond to, if any (only the paper's own settings qualify)."""
    if spec.max_steps != 100 or spec.information != "full" or spec.execution not in (None, "reference", "static"):
        return None
    if (spec.view_radius is not None or spec.protocol == "negotiate" or spec.ranking_method == "logprobs"
            or spec.stream_goals is not None):
        return None  # settings beyond the paper's (issue 10): never beside a paper number
    if spec.policy in ("optimal", "greedy", "random") and spec.protocol == "one-round":
        default = {"optimal": "once", "greedy": "every-step", "random": "once"}[spec.policy]
        return spec.policy if spec.resolved_ranking() == default else None
    if spec.policy == "llm":
        model = (spec.model or "").lower()
        if "llava" in model:
            return "llava-every-step" if spec.resolved_ranking() == "every-step" else None
        dist = "distances" if spec.distances is not False else "no-distances"
        key = f"llm-{spec.resolved_ranking()}-{dist}"
        return key if key in PAPER else None
    return None


def scoring(spec: StrategySpec, configured: StrategySpec | None = None) -> Scoring:
    """How ``spec`` is scored (see the module docstring).

    ``configured`` is the strategy as its file wrote it, when another one ran in
    its place (a stand-in model): the paper row is the configured one's.
    """
    key = paper_key(configured if configured is not None else spec)
    static_run = _static_execution(spec)
    if key is not None and (PAPER[key][0] == "static") != static_run:
        # Optimal walked by the simulation is not the paper's (static) row; Greedy or an LLM row
        # under static execution is not the paper's (simulated) one.
        key = None
    if key is not None:
        return Scoring(PAPER[key][0], key)
    return Scoring("static" if static_run else "executed", None)


def paper_column(spec: StrategySpec) -> Column:
    """The column ``spec`` is scored on (:func:`scoring`)."""
    return scoring(spec).column


def scored_value(row: Mapping[str, Any] | EpisodeRecord, column: str) -> float:
    """An episode's makespan on ``column`` ('static': the t=0 assignment's max distance), from its record
    or its flat row (:meth:`goalassign.records.EpisodeRecord.to_row`)."""
    if isinstance(row, Mapping):
        static, makespan = row.get("static_makespan"), row["makespan"]
    else:
        static, makespan = row.static_makespan, row.makespan
    if column == "static" and static is not None:
        return float(static)
    return float(makespan)


def _static_execution(spec: StrategySpec) -> bool:
    if spec.execution is not None:
        return spec.execution == "static"
    return policy_defaults(spec.policy).static_scoring
