"""Dynamic worlds: :class:`ChangingWorld`, the world of an episode that changes during the run (:mod:`goalassign.events`).

The episode runs the ``reference`` execution model in the one step loop
(:mod:`goalassign.execution.loop`), with this module's :class:`ChangingWorld` as its
world, so between events every rule is the reference one.
Each step ``t``:

1. **Events.** The events of step ``t`` apply in file order: ``add_goal`` adds a
   goal (the next letter; goal ids are the initial goals, then the added ones
   in event order), ``block`` / ``unblock`` make a cell an obstacle or free it,
   ``remove_agent`` takes an agent off the board. Distances are recomputed:
   only the new goals' fields after ``add_goal``, every field after ``block`` or
   ``unblock``. An agent standing on a goal that has just appeared serves it at
   once (service time 0).
2. **Rank and resolve**, as in the reference rules. At a step with events every
   agent on the board re-ranks, whatever the ranking: under ``once`` the agents
   rank at t = 0, at every step with events, and at the step after an agent
   became free again (see 5). Policies read the world as it is now
   (``EpisodeState.scenario`` / ``distances``: the goals that have appeared so
   far, served ones included, and the current obstacles), never the events to
   come.
3. **Move** and 4. **collide**: the reference rules (``navigation: llm`` takes its
   moves from the model under the same rules; with ``view_radius`` each agent
   walks its belief map, :mod:`goalassign.execution.beliefs`).
5. **Finish.** An agent standing on any unserved goal serves it. It is then
   **free again** and stays on the board (a task stream) while some
   ``add_goal`` event is still to come, or while the unserved goals outnumber
   the agents still working (lower-numbered agents first); otherwise it leaves
   the board, as in the reference rules. A free agent with nothing to do stands
   still (and occupies its cell).

Run-time rules of the events (what :func:`goalassign.events.check_events`
cannot decide when the file is loaded):

* ``block`` never moves an agent: one standing on the cell may leave it, and
  nobody may enter it. A blocked goal that is not yet served stays, unreachable,
  until its cell is unblocked.
* ``remove_agent`` of an agent that has already left the board does nothing.
* Events at or after ``max_steps`` never happen.

The episode ends when every goal is served, including every goal a later event
would add (makespan: that step), or at ``max_steps`` (a failure, counted as
``max_steps``), or as soon as no agent is left on the board while goals are
unserved (also a failure, counted as ``max_steps``).

Stats (``EpisodeResult.stats``, in ``--json``, bench rows and the store):
``events`` (events applied), ``goals_total`` (initial goals plus every
``add_goal``), ``goals_served``, ``service_mean`` / ``service_max`` (steps from
a goal's appearance to the arrival that serves it, over served goals; None when
none was served) and ``throughput_100`` (goals served per 100 steps of the
episode). ``sum_of_costs`` is the sum of the service times (None on failure);
``static_makespan`` and ``optimal_makespan`` are None (no static assignment
scores a changing world). The compiled kernel (:mod:`goalassign.execution.kernel`)
never runs a dynamic episode.

With ``view_radius`` (greedy, llm) every agent ranks and walks on its own
belief map (:mod:`goalassign.execution.beliefs`): it learns a block, an unblock or a new goal
when the cell is in view (``goals_known``: every goal as soon as it appears).
"""


from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from ..distance import Distances, distance_fields, field_dtype
from ..events import Event, stream_events
from ..records import DynamicStats
from ..world import Scenario
from .episode import Episode, Grid
from .result import Outcome
from .rules import finish

if TYPE_CHECKING:
    from .options import EpisodeOptions

__all__ = ["ChangingWorld", "dynamic_stats"]


def dynamic_stats(applied: int, goals_total: int, service: list[int], makespan: int) -> DynamicStats:
    """The dynamic-world stats of an episode (names shared with the report and replay)."""
    return DynamicStats(
        events=int(applied),
        goals_total=int(goals_total),
        goals_served=len(service),
        service_mean=float(np.mean(service)) if service else None,
        service_max=int(max(service)) if service else None,
        throughput_100=100.0 * len(service) / max(int(makespan), 1),
    )


class ChangingWorld:
    """The world of one episode whose events (and task stream) change it: obstacles, the goals so far and
    their fields, which goals appeared and were served when, and the finish rule of a task stream (module
    docstring, 5). A :class:`~goalassign.execution.loop.World` for the step loop."""

    changes_world = True

    def __init__(self, scenario: Scenario, distances: Distances, opts: EpisodeOptions) -> None:
        events = stream_events(scenario, opts.stream_goals, opts.stream_rate, opts.seed)
        k = scenario.k
        self.base = scenario
        self.pending = deque(events)
        self.obstacles = scenario.obstacles.copy()
        self.goals: list[tuple[int, int]] = [(int(r), int(c)) for r, c in scenario.goals.tolist()]
        self.fields = distances.fields
        self.grid = Grid(distances)
        self.applied = 0
        self.adds_left = sum(ev.kind == "add_goal" for ev in events)
        self.goals_total = k + self.adds_left
        self.appeared: list[int] = [0] * k  # step each goal appeared, by goal id
        self.served_at: dict[int, int] = {}
        self.arrivals: list[int | None] = [None] * k
        self.finished_on: list[int | None] = [None] * k

    # --- the World protocol

    def start(self, ep: Episode) -> list[int]:
        changed = self.change(ep, 0)
        return ep.state.active_agents if changed is None else changed

    def over(self, agents: list[int]) -> bool:
        return self.complete() or not agents

    def complete(self) -> bool:
        return len(self.served_at) == self.goals_total

    def change(self, ep: Episode, t: int) -> list[int] | None:
        now: list[Event] = []
        while self.pending and self.pending[0].t == t:
            now.append(self.pending.popleft())
        if not now:
            return None
        self.adds_left -= sum(ev.kind == "add_goal" for ev in now)
        self._apply(ep, now, t)
        self.applied += len(now)
        agents, _ = self.finish(ep, ep.state.active_agents, t)
        return agents

    def finish(self, ep: Episode, agents: list[int], t: int) -> tuple[list[int], bool]:
        """The finish rule; then agents that served a goal are free again or leave."""
        st = ep.state
        still = finish(ep, agents, t, self.arrivals, self.finished_on, False)
        done = sorted(set(agents) - set(still))
        for i in done:
            g = self.finished_on[i]
            assert g is not None
            self.served_at[g] = t
        stay = len(done) if self.adds_left else max(0, len(st.remaining) - len(still))
        freed = done[:stay]
        for i in freed:
            st.active[i] = True
            st.targets[i] = -1
        return sorted(still + freed), bool(freed)

    def outcome(self, t: int, agents: list[int], collisions: int, max_steps: int) -> Outcome:
        failed = not self.complete()
        return Outcome(max_steps if failed else t, failed, self.arrivals, self.finished_on, collisions,
                       None if failed else int(sum(self.times())))

    def stats(self, makespan: int) -> DynamicStats:
        return dynamic_stats(self.applied, self.goals_total, self.times(), makespan)

    # --- the world itself

    def times(self) -> list[int]:
        """Service times of the served goals, by goal id."""
        return [self.served_at[g] - self.appeared[g] for g in sorted(self.served_at)]

    def _apply(self, ep: Episode, events: Sequence[Event], t: int) -> None:
        """Apply one step's events, then hand the episode the new world and its distances."""
        added: list[tuple[int, int]] = []
        reshaped = False
        for ev in events:
            if ev.kind == "add_goal":
                assert ev.cell is not None
                ep.add_goal(len(self.goals), ev.cell)
                self.goals.append(ev.cell)
                added.append(ev.cell)
                self.appeared.append(t)
            elif ev.kind in ("block", "unblock"):
                assert ev.cell is not None
                self.obstacles[ev.cell] = ev.kind == "block"
                reshaped = True
            else:  # remove_agent: off the board (nothing happens to an agent that has left it)
                assert ev.agent is not None
                ep.remove_agent(ev.agent)
        b = self.base
        sc = Scenario(b.size, b.agents, np.asarray(self.goals, dtype=np.int64).reshape(-1, 2), self.obstacles.copy(),
                      b.name, b.meta)
        if reshaped:  # every field changes
            self.fields = distance_fields(sc.obstacles, sc.goals, field_dtype(sc.obstacles))
        elif added:  # only the new goals' fields
            new = distance_fields(sc.obstacles, np.asarray(added, dtype=np.int64), self.fields.dtype)
            self.fields = np.concatenate([self.fields, new])
        dist = Distances.from_fields(sc, self.fields)
        if reshaped:
            self.grid = Grid(dist)
        else:  # same obstacles: the old fields' list copies and the neighbour lists stay valid
            self.grid.arrays = self.fields
        ep.change_world(sc, dist, self.grid)
