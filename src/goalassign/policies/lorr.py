"""Policy ``lorr-greedy`` outside a task pool: the paper's greedy under the LoRR start kit's name.

In a task pool (a strategy with ``horizon``) ``lorr-greedy`` is the scheduler of
:mod:`goalassign.lifelong`: each free agent in turn takes the open task of least whole cost. On a
one-shot world every task is one goal, so that rule is greedy's (each agent in index order takes the
free goal nearest it); :func:`goalassign.execution.run_strategy` runs it as ``greedy``, and this class
is the name's entry in the policy registry.
"""

from __future__ import annotations

from .classical import Greedy


class LorrGreedy(Greedy):
    """:class:`~goalassign.policies.classical.Greedy` under the name ``lorr-greedy``."""

    name = "lorr-greedy"
