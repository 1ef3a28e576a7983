"""How one episode runs: :class:`EpisodeOptions`, the frozen options every execution model reads.

A :class:`~goalassign.spec.StrategySpec` (what a user writes) resolves into one
:class:`EpisodeOptions` in exactly one place, :meth:`EpisodeOptions.from_spec`: every
policy default is applied there (through the spec's ``resolved_*`` methods, which read
:mod:`goalassign.vocab`), so nothing downstream sees a ``None`` that means "the default".
The ``None`` values left are real settings: ``view_radius=None`` is full information and
``stream_goals=None`` is no task stream.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

from ..vocab import (
    DEFAULT_LOST_TARGET,
    DEFAULT_MAPF_SOLVER,
    DEFAULT_MAX_STEPS,
    DEFAULT_MESSAGE_TOKENS,
    DEFAULT_REASSIGN,
    DEFAULT_ROUNDS,
    DEFAULT_SWITCH_PENALTY,
    EXECUTIONS,
    LOST_TARGETS,
    NAVIGATIONS,
    PROTOCOLS,
    RANKINGS,
    Execution,
    LostTarget,
    MapfSolver,
    Navigation,
    ProtocolMode,
    RankingMode,
    Reassign,
    check,
)

if TYPE_CHECKING:
    from ..spec import StrategySpec

__all__ = ["EpisodeOptions"]


@dataclass(frozen=True)
class EpisodeOptions:
    """How one episode runs: every setting of :func:`goalassign.execution.run_episode` but the world,
    the policy and its distances.

    Construction raises ValueError for an option outside the vocabulary (:mod:`goalassign.vocab`) or a
    combination that cannot run. The defaults are :class:`~goalassign.spec.StrategySpec`'s resolved ones.
    """

    execution: Execution = "reference"
    ranking: RankingMode = "every-step"
    protocol: ProtocolMode = "one-round"
    #: Step limit; not finishing within it is a failure, counted as ``max_steps``.
    max_steps: int = DEFAULT_MAX_STEPS
    #: Seed of the policy's randomness and of a task stream.
    seed: int = 0
    #: Display name of the strategy (the policy's name when empty).
    strategy: str = ""
    trial: int = 0
    record_steps: bool = False
    mapf_solver: MapfSolver = DEFAULT_MAPF_SOLVER
    lost_target: LostTarget = DEFAULT_LOST_TARGET
    #: Partial observability (:mod:`goalassign.execution.beliefs`); None is full information.
    view_radius: int | None = None
    goals_known: bool = False
    #: Protocol ``negotiate`` (:mod:`goalassign.execution.negotiation`): rounds and tokens per message.
    rounds: int = DEFAULT_ROUNDS
    message_tokens: int = DEFAULT_MESSAGE_TOKENS
    #: ``"llm"`` asks every agent's model for its moves (:mod:`goalassign.execution.navigation`).
    navigation: Navigation = "bfs"
    #: A seeded task stream (:func:`goalassign.events.poisson_stream`): goals and goals per step.
    stream_goals: int | None = None
    stream_rate: float | None = None
    #: A lifelong task pool (:mod:`goalassign.lifelong`): its steps (None: a one-shot episode), whether a
    #: held task may change hands before pickup, and the cost of such a switch.
    horizon: int | None = None
    reassign: Reassign = DEFAULT_REASSIGN
    switch_penalty: int = DEFAULT_SWITCH_PENALTY

    def __post_init__(self) -> None:
        check(self.execution, EXECUTIONS, "execution")
        check(self.ranking, RANKINGS, "ranking")
        check(self.protocol, PROTOCOLS, "protocol")
        if self.max_steps < 1:
            raise ValueError("max_steps must be >= 1")
        check(self.lost_target, LOST_TARGETS, "lost_target")
        check(self.navigation, NAVIGATIONS, "navigation")
        if self.navigation == "llm" and self.execution != "reference":
            raise ValueError("navigation 'llm' needs execution 'reference'")

    @classmethod
    def from_spec(cls, spec: StrategySpec, *, seed: int = 0, trial: int = 0,
                  record_steps: bool = False) -> EpisodeOptions:
        """The options of one episode of ``spec`` (every default resolved here, and only here)."""
        rounds, message_tokens = spec.resolved_negotiation()
        return cls(
            execution=spec.resolved_execution(),
            ranking=spec.resolved_ranking(),
            protocol=spec.protocol,
            max_steps=spec.max_steps,
            seed=seed,
            strategy=spec.display_name,
            trial=trial,
            record_steps=record_steps,
            mapf_solver=spec.mapf_solver,
            lost_target=spec.resolved_lost_target(),
            view_radius=spec.view_radius,
            goals_known=bool(spec.goals_known),
            rounds=rounds,
            message_tokens=message_tokens,
            navigation=spec.navigation or "bfs",
            stream_goals=spec.stream_goals,
            stream_rate=spec.stream_rate,
            horizon=spec.horizon,
            reassign=spec.resolved_reassign(),
            switch_penalty=spec.resolved_switch_penalty(),
        )

    def with_(self, **changes: Any) -> EpisodeOptions:
        """A copy with some options changed (validated again)."""
        return replace(self, **changes)

    @property
    def changing_world(self) -> bool:
        """Whether these options alone make the world change during the episode (a task stream)."""
        return self.stream_goals is not None
