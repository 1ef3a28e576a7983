"""The execution models, one module each, behind one registry.

:data:`REGISTRY` maps each :data:`~goalassign.vocab.Execution` name to its
:class:`~goalassign.execution.models.base.ExecutionModel`. A new execution model is one
module here and one entry below (plus its name in :data:`goalassign.vocab.EXECUTIONS`).
"""

from __future__ import annotations

from ...vocab import EXECUTIONS, Execution
from . import mapf, pibt, reference, static, strict
from .base import ExecutionModel, Start

__all__ = ["REGISTRY", "ExecutionModel", "Start", "model"]

#: Every execution model, by name.
REGISTRY: dict[str, ExecutionModel] = {m.name: m for m in (reference.MODEL, static.MODEL, strict.MODEL, mapf.MODEL,
                                                           pibt.MODEL)}
assert set(REGISTRY) == set(EXECUTIONS), "every Execution name has one model"


def model(name: Execution) -> ExecutionModel:
    """The execution model called ``name``."""
    return REGISTRY[name]
