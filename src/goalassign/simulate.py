"""Deprecated alias of :mod:`goalassign.execution` (kept while the tree moves; import from there)."""

from .execution import EpisodeOptions, EpisodeResult, run_episode, run_strategy

__all__ = ["EpisodeOptions", "EpisodeResult", "run_episode", "run_strategy"]
