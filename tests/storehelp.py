"""A results store made by hand in the tests: strategies registered and one run opened."""

from __future__ import annotations

from collections.abc import Sequence

from goalassign.experiment import Store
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
