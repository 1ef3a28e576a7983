"""goalassign: decentralized multi-agent goal assignment on grids.

The data flows one way: world -> distances -> rankings -> protocol -> execution
-> records -> report. The most used pieces are re-exported here::

    from goalassign import generate, Distances, optimal, run_strategy
"""

from __future__ import annotations

from .distance import UNREACHABLE, Distances, distance_fields
from .generate import PRESETS, GeneratorSpec, generate
from .protocol import serial_dictatorship
from .runtime import Runtime
from .simulate import EpisodeResult, run_episode
from .solvers import Assignment, brute_force, min_sum, optimal
from .spec import StrategySpec
from .world import Scenario, ScenarioError, goal_label, load_scenario, save_scenario

__version__ = "0.1.0"


def run_strategy(scenario: Scenario, spec: StrategySpec | str, *, seed: int = 0, trial: int = 0,
                 distances: Distances | None = None, record_steps: bool = False,
                 runtime: Runtime | None = None) -> EpisodeResult:
    """Run a strategy (a :class:`StrategySpec` or a bare policy name) on one scenario.

    ``runtime`` says where LLM policies cache and record calls (see :class:`Runtime`).
    """
    from .policies import make_policy

    if isinstance(spec, str):
        spec = StrategySpec(policy=spec)  # type: ignore[arg-type,unused-ignore]
    policy = make_policy(spec, runtime)
    try:
        return run_episode(
            scenario,
            policy,
            execution=spec.resolved_execution(),  # type: ignore[arg-type]
            ranking=spec.resolved_ranking(),  # type: ignore[arg-type]
            protocol=spec.protocol,
            max_steps=spec.max_steps,
            seed=seed,
            strategy=spec.display_name,
            trial=trial,
            distances=distances,
            record_steps=record_steps,
            mapf_solver=spec.mapf_solver,
            lost_target=spec.resolved_lost_target(),  # type: ignore[arg-type]
        )
    finally:
        policy.close()


__all__ = [
    "UNREACHABLE", "Assignment", "Runtime", "Distances", "EpisodeResult", "GeneratorSpec", "PRESETS",
    "Scenario", "ScenarioError", "StrategySpec", "brute_force", "distance_fields", "generate",
    "goal_label", "load_scenario", "min_sum", "optimal", "run_episode", "run_strategy",
    "save_scenario", "serial_dictatorship", "__version__",
]
