"""Deprecated alias of :mod:`goalassign.execution.episode` and :mod:`goalassign.execution.rules`."""

from .execution.episode import Episode, Grid
from .execution.rules import bfs_path, collide, drop_lost_targets, finish, step_reference, step_strict

__all__ = ["Episode", "Grid", "bfs_path", "collide", "drop_lost_targets", "finish", "step_reference", "step_strict"]
