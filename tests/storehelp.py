"""A results store made by hand in the tests: strategies registered and one run opened."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from goalassign.experiment import Store
from goalassign.records import EpisodeRecord
from goalassign.spec import StrategySpec


def open_run(store: Store, specs: Sequence[StrategySpec]) -> int:
    """Register ``specs`` in order (as an experiment would, no fallback, no world limit) and start one
    inline run; returns its id, for ``store.add_episode(..., run_id=...)``."""
    for pos, spec in enumerate(specs):
        store.register_strategy(name=spec.display_name, fingerprint=spec.fingerprint(), policy=spec.policy,
                                options=spec.options(), configured=spec.model_dump(exclude_none=True),
                                model_used="-", fallback=False, note="", position=pos, world_limit=None,
                                skipped=False)
    return store.start_run(experiment_file=None, experiment_hash="x", experiment_json="{}", argv=[],
                           executor="inline", workers=1, full=False, notes=[])


def episode_record(world: str, strategy: str, *, k: int, makespan: int, static: int | None = None,
                   optimal: int | None = None, collisions: int = 0, failed: bool = False,
                   stats: dict[str, Any] | None = None, calls: Sequence[dict[str, Any]] = (), trial: int = 0,
                   seed: int = 0) -> EpisodeRecord:
    """A stored episode made by hand: agent ``i`` walks from ``(0, i)`` to ``(1, i)`` and finishes on goal ``i``
    at step 1; ``calls`` are call records in their stored form (``ModelCall.to_record``'s keys: ``step``, ``agent``
    from 1, ``model``, ``prompt_tokens``, ...)."""
    return EpisodeRecord.from_dict(
        {"world": world, "strategy": strategy, "execution": "reference", "ranking": "every-step", "k": k,
         "makespan": makespan, "failed": failed, "collisions": collisions,
         "static_makespan": makespan if static is None else static, "optimal_makespan": optimal,
         "sum_of_costs": None, "arrivals": [1] * k, "finished_on": list(range(k)), "initial_targets": list(range(k)),
         "paths": [[[0, i], [1, i]] for i in range(k)], "steps": [], "stats": stats or {}, "calls": list(calls)},
        trial=trial, seed=seed)
