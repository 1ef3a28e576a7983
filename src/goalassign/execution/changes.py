"""Dynamic worlds: an episode whose world changes during the run (:mod:`goalassign.events`).

The episode runs the ``reference`` execution model with the state and rules of
:mod:`goalassign.episode` (``Episode``, ``step_reference``, ``finish``,
``drop_lost_targets``), so between events every rule is the reference one.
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
   walks its belief map, :mod:`goalassign.views`).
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
scores a changing world). The compiled kernel (:mod:`goalassign.simkernel`)
never runs a dynamic episode.

With ``view_radius`` (greedy, llm) every agent ranks and walks on its own
belief map (:mod:`goalassign.views`): it learns a block, an unblock or a new goal
when the cell is in view (``goals_known``: every goal as soon as it appears).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from dataclasses import replace
from typing import Any

import numpy as np

from .distance import Distances, agent_goal_matrix, distance_fields, field_dtype
from .episode import Episode, Grid, drop_lost_targets, finish, step_reference
from .errors import InputError
from .events import Event, stream_events
from .policies.base import Policy
from .simulate import EpisodeOptions, EpisodeResult, Outcome, episode_result
from .state import EpisodeContext
from .world import Scenario

__all__ = ["dynamic_stats", "run_dynamic"]


class _WorldDistances(Distances):
    """The distance fields of a world as the events left it (given, not computed here)."""

    def __init__(self, scenario: Scenario, fields: np.ndarray) -> None:
        self.scenario = scenario
        self.fields = fields
        self.matrix = agent_goal_matrix(fields, scenario.agents)


class _World:
    """The changing world of one episode: obstacles, the goals so far, their fields, and the step loop's grid."""

    def __init__(self, scenario: Scenario, distances: Distances, ep: Episode) -> None:
        self.base = scenario
        self.ep = ep
        self.obstacles = scenario.obstacles.copy()
        self.goals: list[tuple[int, int]] = [(int(r), int(c)) for r, c in scenario.goals.tolist()]
        self.fields = distances.fields
        self.grid = Grid(distances)
        ep.field, ep.neighbours = self.grid.field, self.grid.neighbours

    def apply(self, events: Sequence[Event], t: int, appeared: list[int]) -> None:
        """Apply one step's events, then hand the episode the new world and its distances."""
        st = self.ep.state
        added: list[tuple[int, int]] = []
        reshaped = False
        for ev in events:
            if ev.kind == "add_goal":
                assert ev.cell is not None
                g = len(self.goals)
                self.goals.append(ev.cell)
                added.append(ev.cell)
                st.remaining.append(g)  # ids grow, so ``remaining`` stays in letter order
                self.ep.goal_at[ev.cell] = g
                appeared.append(t)
            elif ev.kind in ("block", "unblock"):
                assert ev.cell is not None
                self.obstacles[ev.cell] = ev.kind == "block"
                reshaped = True
            else:  # remove_agent: off the board (nothing happens to an agent that has left it)
                assert ev.agent is not None
                st.active[ev.agent] = False
                st.targets[ev.agent] = -1
        b = self.base
        sc = Scenario(b.size, b.agents, np.asarray(self.goals, dtype=np.int64).reshape(-1, 2), self.obstacles.copy(),
                      b.name, b.meta)
        if reshaped:  # every field changes
            self.fields = distance_fields(sc.obstacles, sc.goals, field_dtype(sc.obstacles))
        elif added:  # only the new goals' fields
            new = distance_fields(sc.obstacles, np.asarray(added, dtype=np.int64), self.fields.dtype)
            self.fields = np.concatenate([self.fields, new])
        dist = _WorldDistances(sc, self.fields)
        if reshaped:
            self.grid = Grid(dist)
            self.ep.field, self.ep.neighbours = self.grid.field, self.grid.neighbours
        else:  # same obstacles: the old fields' list copies and the neighbour lists stay valid
            self.grid.arrays = self.fields
        self.ep.sc = sc
        self.ep.dist = dist
        st.scenario = sc
        st.distances = dist
        if self.ep.beliefs is not None:
            self.ep.beliefs.world_changed(sc)


def dynamic_stats(applied: int, goals_total: int, service: list[int], makespan: int) -> dict[str, Any]:
    """The dynamic-world stats of an episode (names shared with the report and replay)."""
    return {
        "events": int(applied),
        "goals_total": int(goals_total),
        "goals_served": len(service),
        "service_mean": float(np.mean(service)) if service else None,
        "service_max": int(max(service)) if service else None,
        "throughput_100": 100.0 * len(service) / max(int(makespan), 1),
    }


class _Service:
    """Which goals appeared and were served when, and the finish rule of a task stream (module docstring, 5)."""

    def __init__(self, ep: Episode, events: Sequence[Event]) -> None:
        k = ep.sc.k
        self.ep = ep
        self.adds_left = sum(ev.kind == "add_goal" for ev in events)
        self.goals_total = k + self.adds_left
        self.appeared: list[int] = [0] * k  # step each goal appeared, by goal id
        self.served_at: dict[int, int] = {}
        self.arrivals: list[int | None] = [None] * k
        self.finished_on: list[int | None] = [None] * k

    @property
    def all_served(self) -> bool:
        return len(self.served_at) == self.goals_total

    def serve(self, agents: list[int], now: int) -> tuple[list[int], bool]:
        """The finish rule; then agents that served a goal are free again or leave. Returns the agents on the
        board and whether one became free again."""
        st = self.ep.state
        still = finish(self.ep, agents, now, self.arrivals, self.finished_on, False)
        done = sorted(set(agents) - set(still))
        for i in done:
            g = self.finished_on[i]
            assert g is not None
            self.served_at[g] = now
        stay = len(done) if self.adds_left else max(0, len(st.remaining) - len(still))
        freed = done[:stay]
        for i in freed:
            st.active[i] = True
            st.targets[i] = -1
        return sorted(still + freed), bool(freed)

    def times(self) -> list[int]:
        """Service times of the served goals, by goal id."""
        return [self.served_at[g] - self.appeared[g] for g in sorted(self.served_at)]


def _start(scenario: Scenario, policy: Policy, base: Distances, opts: EpisodeOptions) -> tuple[Episode, _World]:
    """The episode and its changing world at t = 0: the agents see the world now, not the events to come."""
    policy.start(EpisodeContext(scenario, base, opts.seed, scenario.name, opts.trial))
    ep = Episode(scenario, policy, base, opts.protocol, opts.record_steps)
    ep.negotiation = (int(opts.rounds), int(opts.message_tokens))
    ep.state.scenario = replace(scenario, events=())
    world = _World(scenario, base, ep)
    if opts.view_radius is not None:  # partial observability (goalassign.views), told of every change of the world
        from .views import Beliefs

        ep.beliefs = Beliefs(ep.state.scenario, opts.view_radius, opts.goals_known)
        ep.beliefs.dynamic = True
    return ep, world


def run_dynamic(scenario: Scenario, policy: Policy, opts: EpisodeOptions | None = None, *,
                distances: Distances | None = None) -> EpisodeResult:
    """Run one episode of ``scenario`` with its events, plus the task stream of ``opts`` (``stream_goals``
    goals at ``stream_rate`` goals per step, :func:`goalassign.events.poisson_stream`, seeded by ``seed``),
    under the reference rules (module docstring). ``distances``: the world's fields at t = 0 before its
    events (what :class:`~goalassign.distance.Distances` computes for ``scenario``), if at hand.
    :func:`goalassign.simulate.run_episode` comes here for a world that changes."""
    opts = opts if opts is not None else EpisodeOptions()
    what = f"world {scenario.name or '(unnamed)'} changes during the episode (events or a task stream)"
    if opts.execution != "reference":
        raise InputError(f"{what}: it runs under execution 'reference' only, not {opts.execution!r}")
    events = stream_events(scenario, opts.stream_goals, opts.stream_rate, opts.seed)
    step = step_reference
    if opts.navigation == "llm":
        from .navigation import step_llm

        step = step_llm
    base = distances if distances is not None else Distances(scenario)
    ep, world = _start(scenario, policy, base, opts)
    ranking, max_steps, lost_target = opts.ranking, opts.max_steps, opts.lost_target
    st, svc = ep.state, _Service(ep, events)
    pending = deque(events)
    applied = collisions = t = 0
    rank = True  # whether the agents rank at this step under 'once'
    initial: list[int] | None = None
    agents = st.active_agents
    while t < max_steps:
        now: list[Event] = []
        while pending and pending[0].t == t:
            now.append(pending.popleft())
        if now:
            svc.adds_left -= sum(ev.kind == "add_goal" for ev in now)
            world.apply(now, t, svc.appeared)
            applied += len(now)
            rank = True
            agents, _ = svc.serve(st.active_agents, t)
        if svc.all_served or not agents:
            break
        if rank or ranking == "every-step":
            # With nothing to rank, every agent stands until a goal appears.
            st.targets = ep.rank_and_resolve(agents) if st.remaining else np.full(scenario.k, -1, dtype=np.int64)
            rank = False
        if initial is None:
            initial = [int(g) for g in st.targets]
        collisions += step(ep, agents)
        t += 1
        st.t = t
        agents, freed = svc.serve(agents, t)
        rank = rank or freed
        if ranking == "once" and lost_target == "stand":
            drop_lost_targets(st, agents)
        if svc.all_served:
            break

    failed = not svc.all_served
    service = svc.times()
    out = Outcome(max_steps if failed else t, failed, svc.arrivals, svc.finished_on, collisions,
                   None if failed else int(sum(service)))
    return episode_result(ep, out, opts, initial=initial if initial is not None else [-1] * scenario.k,
                          static_makespan=None, optimal_makespan=None,
                          extra_stats=dynamic_stats(applied, svc.goals_total, service, out.makespan))
