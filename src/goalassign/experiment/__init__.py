"""Experiments: an experiment file, a resumable parallel runner and a SQLite results store.

::

    from goalassign.experiment import load_experiment, run_experiment, Store

    exp = load_experiment("experiments/paper.yaml")
    summary = run_experiment(exp, out="runs/paper", workers=2)
    with Store("runs/paper", create=False) as store:
        rows = store.episodes()
"""

from __future__ import annotations

from .config import (
    Experiment,
    Fallback,
    StrategyEntry,
    Worlds,
    load_experiment,
    parse_experiment,
    resolve_plan,
)
from .runner import RunSummary, build_worlds, episode_seed, run_experiment
from .store import STORE_NAME, Store

__all__ = [
    "Experiment", "Fallback", "RunSummary", "STORE_NAME", "Store", "StrategyEntry", "Worlds",
    "build_worlds", "episode_seed", "load_experiment", "parse_experiment", "resolve_plan", "run_experiment",
]
