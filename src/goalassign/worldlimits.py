"""What a scenario may hold, and the error a scenario that breaks a rule raises.

Below :mod:`goalassign.world` and :mod:`goalassign.events`, which both read
these (a world's loader checks its size and agents, an event list the goals it
adds), so neither has to import the other for them. Import them from
:mod:`goalassign.world`, their public home; this module exists so that the
events can be checked without the world module.
"""

from __future__ import annotations

from .errors import InputError

__all__ = ["MAX_AGENTS", "MAX_RECTS", "MAX_SIZE", "ScenarioError"]

#: Largest grid side accepted (a 4096x4096 grid of int32 distance fields is 64 MiB per goal).
MAX_SIZE = 4096
#: Largest number of agents (and goals) accepted.
MAX_AGENTS = 20_000
#: Most ``obstacle_rects`` a scenario may list.
MAX_RECTS = 10_000


class ScenarioError(InputError):
    """A scenario (or file) is invalid. ``str(err)`` is a one-line message."""
