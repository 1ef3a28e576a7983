"""Execution: one episode, from the targets resolved at t = 0 to its :class:`EpisodeResult` (the one episode record type, :class:`goalassign.records.EpisodeRecord`).

| module | what it owns |
|---|---|
| :mod:`.options` | :class:`EpisodeOptions`, the frozen options of one episode (built once from a spec) |
| :mod:`.episode` | :class:`~.episode.Episode`, one episode's state, built once; its :class:`~.episode.Grid` |
| :mod:`.rules` | the step rules: reference, strict, collide, finish, lost targets |
| :mod:`.loop` | the one step loop, and the :class:`~.loop.World` it runs in (fixed here) |
| :mod:`.changes` | a world that changes during the episode: events and task streams |
| :mod:`.beliefs` | what each agent believes under partial observability (``view_radius``) |
| :mod:`.kernel` | the reference rules compiled with numba, for the classical policies |
| :mod:`.models` | one module per execution model, behind ``REGISTRY`` |
| :mod:`.run` | :func:`run_episode` and :func:`run_strategy` |
| :mod:`.result` | :class:`Outcome` and :class:`EpisodeResult` |

Execution reads policies through the :class:`~goalassign.policies.base.Policy` interface only: nothing here
imports :mod:`goalassign.llm` or :mod:`goalassign.policies.llm`.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from .options import EpisodeOptions
    from .result import EpisodeResult, Outcome
    from .run import run_dynamic, run_episode, run_strategy

#: Re-exported name -> the submodule that defines it (imported on first use, so that importing one
#: submodule, e.g. the kernel or the beliefs, does not load the rest).
_EXPORTS = {"EpisodeOptions": "options", "EpisodeResult": "result", "Outcome": "result",
            "run_dynamic": "run", "run_episode": "run", "run_strategy": "run"}


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value
    return value

__all__ = ["EpisodeOptions", "EpisodeResult", "Outcome", "run_dynamic", "run_episode", "run_strategy"]
