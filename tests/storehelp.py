"""A results store made by hand in the tests: strategies registered and one run opened."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from goalassign.experiment import Store
from goalassign.llm.callrecord import ModelCall
from goalassign.records import EpisodeRecord, EpisodeStats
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


def model_call(world: str, strategy: str, *, trial: int = 0, step: int = 0, agent: int = 1,
               model: str | None = "m", prompt_tokens: int = 0, completion_tokens: int = 0,
               backend: str = "openai") -> ModelCall:
    """One answered ranking call made by hand (``agent`` is the number from 1, as stored)."""
    return ModelCall(kind="rank", world=world, trial=trial, strategy=strategy, fingerprint="-", agent=agent - 1,
                     step=step, round=1, backend=backend, parameters={}, messages=(), model=model,
                     response="A", status="ok", prompt_tokens=prompt_tokens, completion_tokens=completion_tokens)


def episode_record(world: str, strategy: str, *, k: int, makespan: int, static: int | None = None,
                   optimal: int | None = None, collisions: int = 0, failed: bool = False,
                   stats: dict[str, Any] | None = None, calls: Sequence[dict[str, Any]] = (), trial: int = 0,
                   seed: int = 0) -> EpisodeRecord:
    """A stored episode made by hand: agent ``i`` walks from ``(0, i)`` to ``(1, i)`` and finishes on goal ``i``
    at step 1; ``calls`` are :func:`model_call`'s keywords (``step``, ``agent`` from 1, ``model``,
    ``prompt_tokens``, ...)."""
    return EpisodeRecord(
        world=world, strategy=strategy, execution="reference", ranking="every-step", agents=k, makespan=makespan,
        failed=failed, collisions=collisions, static_makespan=makespan if static is None else static,
        optimal_makespan=optimal, sum_of_costs=None, arrivals=[1] * k, finished_on=list(range(k)),
        initial_targets=list(range(k)), paths=[[(0, i), (1, i)] for i in range(k)],
        stats=EpisodeStats.from_flat(stats or {}),
        calls=[model_call(world, strategy, trial=trial, **c) for c in calls], trial=trial, seed=seed)
