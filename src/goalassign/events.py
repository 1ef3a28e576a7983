"""Dynamic worlds: the events that change a world during an episode, and seeded task streams.

A scenario file may list ``events``, each a mapping with the step ``t`` and
exactly one change::

    events:
      - {t: 5, add_goal: [2, 3]}     # a new goal appears on cell [2, 3]
      - {t: 8, block: [4, 4]}        # the cell becomes an obstacle
      - {t: 12, unblock: [4, 4]}     # the cell is free again
      - {t: 10, remove_agent: 3}     # agent 3 (1-based, as in the public form) leaves the board

Events are listed in time order; several may share a step and then apply in
file order. An event at step ``t`` changes the world before that step's
ranking (:mod:`goalassign.execution.changes` runs the episode; ``docs/beyond.md``,
"Dynamic worlds", states every rule).

What can be checked without running an episode is checked when the file is
loaded, and a problem is one line (:class:`~goalassign.world.ScenarioError`)
naming the file and the event:

* ``t`` is an integer in ``0 .. MAX_EVENT_T``; events are in time order; at most
  :data:`MAX_EVENTS` of them;
* cells are ``[row, col]`` integer pairs inside the grid;
* ``add_goal`` on a cell that is an obstacle at that point (after the earlier
  events), or on a cell that holds or held a goal (a cell holds at most one
  goal in an episode), is refused;
* ``block`` of a cell that is already an obstacle, and ``unblock`` of a cell
  that is not one, are refused;
* ``remove_agent`` names an agent ``1 .. k``, at most once.

What depends on the run is a rule of :mod:`goalassign.execution.changes`: a goal added
under an agent is served at once; a block never moves an agent (one standing
on the cell may leave it, nobody may enter); a blocked goal waits, unreachable,
until its cell is unblocked; removing an agent that has left the board does
nothing; an event at or after the step limit never happens (so a goal it would
add is never served and the episode fails).

:func:`poisson_stream` draws a seeded Poisson stream of ``add_goal`` events on
a world (the ``lifelong`` generator preset, and the ``stream_goals`` /
``stream_rate`` strategy options).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, get_args

import numpy as np

from .errors import InputError
from .fileio import short
from .vocab import DEFAULT_STREAM_RATE, MAX_STREAM_GOALS, MAX_STREAM_RATE
from .worldlimits import MAX_AGENTS, ScenarioError

if TYPE_CHECKING:
    from .world import Scenario

__all__ = ["DEFAULT_STREAM_RATE", "EVENT_KINDS", "MAX_EVENTS", "MAX_EVENT_T", "MAX_STREAM_GOALS", "MAX_STREAM_RATE", "Event",
           "EventKind", "check_events", "merge_events", "parse_events", "poisson_stream", "stream_events"]

#: What an event does.
EventKind = Literal["add_goal", "block", "unblock", "remove_agent"]
EVENT_KINDS: tuple[str, ...] = get_args(EventKind)
#: Most events a scenario may list (and most goals a task stream may add).
MAX_EVENTS = 10_000
#: Latest step an event may name (the largest step limit a strategy accepts).
MAX_EVENT_T = 100_000
#: Key mixed into a task stream's seed, so it never shares a random stream with a world or a policy.
_STREAM_KEY = 0x5EED_57AE


@dataclass(frozen=True)
class Event:
    """One change of the world at the start of step ``t`` (before that step's ranking).

    ``cell`` is the ``(row, col)`` of ``add_goal``, ``block`` and ``unblock``;
    ``agent`` the 0-based index of ``remove_agent`` (agent number ``agent + 1``
    in files and output).
    """

    t: int
    kind: EventKind
    cell: tuple[int, int] | None = None
    agent: int | None = None

    def to_dict(self) -> dict[str, Any]:
        """The file form: ``{"t": 5, "add_goal": [r, c]}`` or ``{"t": 10, "remove_agent": 3}``."""
        if self.kind == "remove_agent":
            assert self.agent is not None
            return {"t": self.t, "remove_agent": self.agent + 1}
        assert self.cell is not None
        return {"t": self.t, self.kind: [self.cell[0], self.cell[1]]}

    def describe(self) -> str:
        """The event in its file form, for messages: ``block [4, 4] at t=8``."""
        if self.agent is not None:
            return f"{self.kind} {self.agent + 1} at t={self.t}"
        cell = "" if self.cell is None else f" [{self.cell[0]}, {self.cell[1]}]"
        return f"{self.kind}{cell} at t={self.t}"


def _error(message: str, source: str | Path | None) -> InputError:
    return ScenarioError(message, source)


def _strict_int(v: Any) -> bool:
    return not isinstance(v, bool) and isinstance(v, int | np.integer)


def parse_events(value: Any, scenario: Scenario, source: str | Path | None = None) -> tuple[Event, ...]:
    """The ``events`` of a scenario file as :class:`Event` records, checked (:func:`check_events`).

    ``value`` is the file's list (None or an empty list: no events); ``scenario`` the world
    they change. Raises :class:`~goalassign.world.ScenarioError` on the first problem.
    """
    if value is None:
        return ()
    if not isinstance(value, list | tuple):
        raise _error(f"'events' must be a list of {{t: ..., <change>: ...}} mappings, got {type(value).__name__}",
                     source)
    if len(value) > MAX_EVENTS:
        raise _error(f"{len(value)} events exceeds the limit of {MAX_EVENTS}", source)
    out = []
    for i, raw in enumerate(value):
        where = f"events[{i}]"
        if not isinstance(raw, dict):
            raise _error(f"{where} must be a mapping like {{t: 5, add_goal: [r, c]}}, got {short(raw)}", source)
        unknown = set(raw) - {"t", *EVENT_KINDS}
        if unknown:
            raise _error(f"{where} has unknown key(s) {short(sorted(map(str, unknown)))}; an event has 't' and one "
                         f"of {', '.join(EVENT_KINDS)}", source)
        if "t" not in raw:
            raise _error(f"{where} has no 't' (the step it happens at)", source)
        t = raw["t"]
        if not _strict_int(t):
            raise _error(f"{where}: 't' must be an integer, got {short(t)}", source)
        kinds = [k for k in EVENT_KINDS if k in raw]
        if len(kinds) != 1:
            raise _error(f"{where} must name exactly one of {', '.join(EVENT_KINDS)}, got "
                         f"{', '.join(kinds) or 'none'}", source)
        kind = kinds[0]
        arg = raw[kind]
        if kind == "remove_agent":
            if not _strict_int(arg):
                raise _error(f"{where}: remove_agent must be an agent number (1..{scenario.k}), got {short(arg)}",
                             source)
            out.append(Event(int(t), "remove_agent", agent=int(arg) - 1))
            continue
        if (not isinstance(arg, list | tuple) or len(arg) != 2 or not all(_strict_int(v) for v in arg)):
            raise _error(f"{where}: {kind} must be a [row, col] pair of integers, got {short(arg)}", source)
        out.append(Event(int(t), kind, cell=(int(arg[0]), int(arg[1]))))  # type: ignore[arg-type]
    events = tuple(out)
    check_events(events, scenario, source)
    return events


def check_events(events: Sequence[Event], scenario: Scenario, source: str | Path | None = None) -> None:
    """Check ``events`` against ``scenario`` statically (the rules of the module docstring).

    Walks the events in order over a copy of the obstacle mask and the set of goal
    cells, so a block or an added goal is judged on the world as the earlier events
    left it. Raises :class:`~goalassign.world.ScenarioError` naming the event.
    """
    if len(events) > MAX_EVENTS:
        raise _error(f"{len(events)} events exceeds the limit of {MAX_EVENTS}", source)
    n = scenario.size
    blocked = scenario.obstacles.copy()
    goal_cells = {(int(r), int(c)) for r, c in scenario.goals.tolist()}
    n_goals = len(goal_cells)
    removed: set[int] = set()
    last = 0
    for i, ev in enumerate(events):
        where = f"events[{i}] ({ev.describe()})"
        if not 0 <= ev.t <= MAX_EVENT_T:
            raise _error(f"{where}: t must be between 0 and {MAX_EVENT_T}", source)
        if ev.t < last:
            raise _error(f"{where} comes after an event at t={last}: list events in time order", source)
        last = ev.t
        if ev.kind == "remove_agent":
            if ev.agent is None or not 0 <= ev.agent < scenario.k:
                raise _error(f"{where}: the world has agents 1..{scenario.k}", source)
            if ev.agent in removed:
                raise _error(f"{where}: agent {ev.agent + 1} is already removed by an earlier event", source)
            removed.add(ev.agent)
            continue
        if ev.kind not in EVENT_KINDS or ev.cell is None:
            raise _error(f"{where}: not an event", source)
        r, c = ev.cell
        if not (0 <= r < n and 0 <= c < n):
            raise _error(f"{where}: the cell is outside the {n}x{n} grid", source)
        if ev.kind == "add_goal":
            if blocked[r, c]:
                raise _error(f"{where}: the cell is an obstacle then", source)
            if (r, c) in goal_cells:
                raise _error(f"{where}: the cell already holds a goal (a cell holds at most one goal)", source)
            goal_cells.add((r, c))
            n_goals += 1
            if n_goals > MAX_AGENTS:
                raise _error(f"{where}: {n_goals} goals exceeds the limit of {MAX_AGENTS}", source)
        elif ev.kind == "block":
            if blocked[r, c]:
                raise _error(f"{where}: the cell is already an obstacle then", source)
            blocked[r, c] = True
        else:
            if not blocked[r, c]:
                raise _error(f"{where}: the cell is not an obstacle then", source)
            blocked[r, c] = False


def merge_events(first: Sequence[Event], second: Sequence[Event]) -> tuple[Event, ...]:
    """Both lists in time order; at one step the events of ``first`` come first (a stable merge)."""
    return tuple(sorted([*first, *second], key=lambda e: e.t))


def poisson_stream(scenario: Scenario, goals: int, rate: float, seed: int | Sequence[int]) -> tuple[Event, ...]:
    """A seeded Poisson stream of ``goals`` ``add_goal`` events on ``scenario``.

    Arrivals form a Poisson process of ``rate`` goals per step: the gaps between
    them are exponential with mean ``1 / rate``, and a goal arriving at time
    ``x`` (``0 < x``) appears at step ``floor(x) + 1``, so the first step of a
    stream is 1 and several goals may appear at one step. Each goal's cell is
    drawn uniformly, without repeats, from the cells that are free in the world,
    reachable from some agent's start cell, and hold no agent's start cell, no
    goal and nothing any of the world's own events touch (so the stream passes
    :func:`check_events` whatever the world's events are).

    ``seed`` (an integer or a sequence of them) fixes everything: the same seed
    and world give the same events on any machine (numpy's PCG64 stream).
    Raises :class:`InputError` when the world has too few such cells.
    """
    if not _strict_int(goals) or not 1 <= int(goals) <= MAX_STREAM_GOALS:
        raise InputError(f"a task stream has 1..{MAX_STREAM_GOALS} goals, got {short(goals)}")
    if isinstance(rate, bool) or not isinstance(rate, int | float) or not 0 < float(rate) <= MAX_STREAM_RATE:
        raise InputError(f"a task stream's rate must be a number in (0, {MAX_STREAM_RATE:g}] goals per step, "
                         f"got {short(rate)}")
    goals = int(goals)
    key = [int(s) for s in (seed if isinstance(seed, Sequence) else (seed,))]
    rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([*(abs(s) for s in key), _STREAM_KEY])))
    cells = _stream_cells(scenario)
    if len(cells) < goals:
        raise InputError(f"world {scenario.name or '(unnamed)'} has {len(cells)} free reachable cells without an agent, "
                         f"a goal or an event, too few for a stream of {goals} goals")
    picked = cells[rng.choice(len(cells), size=goals, replace=False)]
    gaps = -np.log1p(-rng.random(goals)) / float(rate)
    steps = np.floor(np.cumsum(gaps)).astype(np.int64) + 1
    if steps[-1] > MAX_EVENT_T:
        raise InputError(f"a stream of {goals} goals at rate {rate:g} runs past step {MAX_EVENT_T}")
    return tuple(Event(int(t), "add_goal", cell=(int(r), int(c)))
                 for t, (r, c) in zip(steps.tolist(), picked.tolist(), strict=True))


def stream_events(scenario: Scenario, goals: int | None, rate: float | None,
                  seed: int | Sequence[int]) -> tuple[Event, ...]:
    """The world's own events with a task stream of ``goals`` goals merged in (none when ``goals`` is None);
    ``rate`` None is :data:`DEFAULT_STREAM_RATE`."""
    if goals is None:
        return tuple(scenario.events)
    stream = poisson_stream(scenario, goals, DEFAULT_STREAM_RATE if rate is None else rate, seed)
    return merge_events(scenario.events, stream)


def _stream_cells(scenario: Scenario) -> np.ndarray:
    """``(m, 2)`` cells a stream goal may take, in row-major order (see :func:`poisson_stream`)."""
    from scipy import ndimage

    free = ~scenario.obstacles
    labels, _ = ndimage.label(free, structure=[[0, 1, 0], [1, 1, 1], [0, 1, 0]])
    ok = np.isin(labels, labels[scenario.agents[:, 0], scenario.agents[:, 1]]) & free
    ok[scenario.agents[:, 0], scenario.agents[:, 1]] = False
    ok[scenario.goals[:, 0], scenario.goals[:, 1]] = False
    for ev in scenario.events:
        if ev.cell is not None:
            ok[ev.cell] = False
    rows, cols = np.nonzero(ok)
    return np.stack([rows, cols], axis=1).astype(np.int64)
