"""Decentralized assignment under restricted information: simulated message passing.

Each agent knows only its own position and its own distance row (distances from
its cell to every remaining goal) plus what the others broadcast. The network is
complete: a broadcast reaches every agent, and it is counted as **one message**;
a **round** is one synchronous exchange (everybody sends, then everybody
receives). Agents are :class:`Agent` objects that hold nothing but their index
and their own row; every decision an agent takes reads only that row and
broadcast information, so the algorithms are genuinely decentralized.

Public information (prices, winning bids) is the result of applying one fixed,
deterministic rule to the broadcasts every agent receives. Since every agent
receives the same broadcasts it holds an identical copy; the simulation keeps a
single copy (:class:`Ledger`) that agents only *read* -- a pure cache, like
:class:`~goalassign.policies.classical.SolverPolicy`'s shared solution.

Three protocols, each a pure function over a matrix returning
``(Assignment, messages, rounds)`` and each wrapped as a :class:`Policy`:

* :func:`auction` -- Bertsekas' auction (synchronous/Jacobi bidding with
  epsilon-scaling) for the **minimum-sum** assignment. Costs are scaled by
  ``k+1`` so integer arithmetic with a final epsilon of 1 is epsilon = 1/(k+1)
  < 1/k in distance units, which makes the result exactly min-sum. Messages:
  one broadcast per bid.
* :func:`cbaa` -- a consensus-based auction (CBAA, Choi, Brunet & How 2009):
  an unassigned agent bids its score on its best goal it can still win; a
  max-consensus over the broadcast winning bids (ties: lower agent number)
  settles each goal; outbid agents bid again. On a complete network every
  agent holds the same consensus after one exchange, so a broadcast only needs
  to carry the sender's new bid. Messages: one per bid. The result is the
  greedy "closest pair first" assignment, not an optimum.
* :func:`bottleneck` -- decentralized **min-max** assignment, ties by min-sum,
  equal in makespan and sum to :func:`goalassign.solvers.optimal`. Agents agree
  on a lower bound (from the opening round: the largest row minimum) and
  an upper bound (a min-sum auction, then each broadcasts the distance it won).
  They then bisect the threshold ``t`` with feasibility auctions: each agent
  marks the goals of its own row beyond ``t`` as cost 1 and the rest as cost 0,
  an exact auction runs, and each agent broadcasts the distance it won (or -1
  for a goal beyond ``t``: ``k`` messages), so all learn whether everyone can
  be served within ``t`` and the makespan achieved. A last auction on the rows
  restricted to the agreed threshold breaks ties by min-sum.
  ``O(log(UB - LB))`` auctions.

Every protocol opens with one round in which each agent broadcasts the minimum
and maximum of its own row (``k`` messages): that gives the bottleneck lower
bound and a penalty cost for unreachable pairs that exceeds any complete
assignment, so no agent needs to know anything global in advance.

Message complexity (``k`` agents, costs up to ``C``): auction ``O(k^2 log(kC))``
bids in the worst case (eps-scaling) and typically ``O(k log(kC))``; CBAA at
most ``k`` bids per round and at most ``k^2`` bids in total (typically a few
``k``); bottleneck ``O(log C)`` auctions plus ``k`` per probe and ``2k`` for
the bounds. Each message is O(1) numbers (a goal and a bid, or one distance).

Policies: at every ranking call the protocol runs over the current own rows of
the active agents (once per state, cached), and each agent ranks the goal it
won first, the rest by its own distance. Their stats count the protocol's
broadcasts in ``auction_messages`` and its rounds in ``auction_rounds``
(:data:`MESSAGES`, :data:`ROUNDS`), apart from ``messages``: the declarations
of protocol ``negotiate`` (:mod:`goalassign.execution.negotiation`), which a
CBAA row under ``negotiate`` has as well. They always run under restricted
information (the team matrix is never read, whatever the strategy says);
default ranking ``once``. Default execution ``static`` (the BFS length of the
assignment, as for ``optimal`` and ``min-sum``): these are assignment methods,
and scoring them the same way as Optimal keeps the comparison paired.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from ..distance import UNREACHABLE
from ..solvers import Assignment, assignment_cost
from .base import AgentView, EpisodeContext, Information, Policy, Ranking
from .classical import with_idle

__all__ = [
    "Agent",
    "Bus",
    "Ledger",
    "MESSAGES",
    "ROUNDS",
    "ProtocolResult",
    "auction",
    "cbaa",
    "bottleneck",
    "AuctionPolicy",
    "CBAAPolicy",
    "BottleneckPolicy",
]


#: The stats key of a protocol's broadcasts (bids, bounds, won distances): never ``messages``, which
#: counts protocol ``negotiate``'s declarations, so that a row under ``negotiate`` has both apart.
MESSAGES = "auction_messages"
#: The stats key of a protocol's synchronous rounds (``rounds`` is protocol ``negotiate``'s option).
ROUNDS = "auction_rounds"


class ProtocolResult(NamedTuple):
    """``(assignment, messages, rounds)`` of one protocol run."""

    assignment: Assignment
    messages: int
    rounds: int


class Bus:
    """A complete broadcast network that counts what goes over it.

    :meth:`broadcast` queues one message (counted once, whatever the number of
    receivers); :meth:`deliver` ends a synchronous round and hands every
    queued message to everybody.
    """

    def __init__(self) -> None:
        self.messages = 0
        self.rounds = 0
        self._outbox: list[tuple[int, Any]] = []

    def broadcast(self, sender: int, payload: Any) -> None:
        self._outbox.append((sender, payload))
        self.messages += 1

    def deliver(self) -> list[tuple[int, Any]]:
        self.rounds += 1
        out, self._outbox = self._outbox, []
        return out


@dataclass
class Ledger:
    """Public state every agent derives identically from the broadcasts.

    ``price[j]`` is goal j's current price (auction) or winning bid (CBAA),
    ``owner[j]`` the agent holding it (-1 if none), ``goal_of[i]`` agent i's
    goal as everyone knows it from the broadcasts (-1 if none).
    """

    price: np.ndarray
    owner: np.ndarray
    goal_of: np.ndarray

    @classmethod
    def empty(cls, n_agents: int, n_goals: int) -> Ledger:
        return cls(
            np.zeros(n_goals, dtype=np.int64),
            np.full(n_goals, -1, dtype=np.int64),
            np.full(n_agents, -1, dtype=np.int64),
        )


class Agent:
    """One agent: its index and its **own** distance row, nothing else.

    ``row[j]`` is the BFS distance to goal j (:data:`UNREACHABLE` = -1). Every
    method reads only ``self.row`` and public information passed in.
    """

    __slots__ = ("index", "row", "_cost", "_base")

    def __init__(self, index: int, row: np.ndarray) -> None:
        self.index = index
        self.row = np.asarray(row, dtype=np.int64)
        self._cost = self.row
        self._base = -self.row

    # -- local views of the own row ---------------------------------------------------
    def use_costs(self, big: int, threshold: int | None = None) -> None:
        """Cost row used by the next auction: unreachable (or above ``threshold``) costs ``big``."""
        bad = self.row == UNREACHABLE
        if threshold is not None:
            bad |= self.row > threshold
        self._cost = np.where(bad, big, self.row)

    def use_threshold(self, threshold: int) -> None:
        """0/1 cost row for a feasibility auction: 1 for a goal beyond ``threshold`` (or unreachable)."""
        self._cost = ((self.row == UNREACHABLE) | (self.row > threshold)).astype(np.int64)

    def within(self, goal: int, threshold: int) -> bool:
        return UNREACHABLE < int(self.row[goal]) <= threshold

    def own_min(self) -> int:
        """Smallest reachable distance in the own row (-1 if none)."""
        ok = self.row[self.row != UNREACHABLE]
        return int(ok.min()) if ok.size else UNREACHABLE

    def own_max(self) -> int:
        ok = self.row[self.row != UNREACHABLE]
        return int(ok.max()) if ok.size else 0

    def reported_cost(self, goal: int) -> int:
        """What the agent broadcasts about the goal it won: its cost under the current restriction."""
        return int(self._cost[goal])

    # -- auction ------------------------------------------------------------------------
    def start_auction(self, scale: int) -> None:
        self._base = -scale * self._cost

    def auction_bid(self, price: np.ndarray, eps: int) -> tuple[int, int]:
        """Best goal under ``value = -scale*cost - price`` and the bid that keeps eps-CS."""
        value = self._base - price
        j = int(np.argmax(value))
        best = int(value[j])
        if value.shape[0] > 1:
            value[j] = np.iinfo(np.int64).min
            second = int(value.max())
        else:
            second = best
        return j, int(price[j]) + (best - second) + eps

    # -- CBAA ---------------------------------------------------------------------------
    def cbaa_bid(self, winning: np.ndarray, winner: np.ndarray, top: int) -> tuple[int, int] | None:
        """Best goal the agent can still win with score ``top - cost`` (ties: lower goal), or None."""
        score = top - self._cost
        can = (score > winning) | ((score == winning) & ((winner < 0) | (self.index < winner)))
        if not can.any():
            return None
        masked = np.where(can, score, np.iinfo(np.int64).min)
        j = int(np.argmax(masked))
        return j, int(score[j])


def _agents(D: np.ndarray) -> list[Agent]:
    from ..solvers import _check

    m = _check(D)
    return [Agent(i, m[i]) for i in range(m.shape[0])]


def _bounds(agents: list[Agent], bus: Bus) -> tuple[int, int]:
    """One counted round: each agent broadcasts (min, max) of its own row.

    Returns the lower bound ``max_i min_j D_ij`` (-1 if some agent reaches no
    goal) and the penalty ``big`` for unreachable or forbidden pairs, larger
    than the sum of any k finite entries.
    """
    for a in agents:
        bus.broadcast(a.index, (a.own_min(), a.own_max()))
    got = [payload for _, payload in bus.deliver()]
    lows = [lo for lo, _ in got]
    lb = UNREACHABLE if UNREACHABLE in lows else max(lows, default=0)  # max() alone hid a -1
    top = max((hi for _, hi in got), default=0)
    return lb, (top + 1) * max(1, len(agents)) + 1


def _result(D: np.ndarray, goal_of: np.ndarray, solver: str) -> Assignment:
    m = np.asarray(D, dtype=np.int64)
    mk, total = assignment_cost(m, goal_of)
    if mk is None:
        return Assignment(goal_of, None, None, False, solver)
    return Assignment(goal_of, mk, total, True, solver)


def _run_auction(agents: list[Agent], n_goals: int, bus: Bus, scale: int) -> np.ndarray:
    """Jacobi auction with eps-scaling over the agents' current cost rows; returns goal_of."""
    n = len(agents)
    ledger = Ledger.empty(n, n_goals)
    if n == 0:
        return ledger.goal_of
    for a in agents:
        a.start_auction(scale)
    span = max(int(a._cost.max()) - int(a._cost.min()) for a in agents) * scale
    # eps-scaling keeps prices between phases; that is only valid for square problems
    # (with spare goals, unassigned goals must keep the lowest price), so those get one phase.
    eps = max(1, span // 4) if n == n_goals else 1
    while True:
        ledger.owner[:] = -1
        ledger.goal_of[:] = -1
        while (ledger.goal_of < 0).any():
            for i in np.flatnonzero(ledger.goal_of < 0).tolist():
                # every unassigned agent bids, from its own row and the public prices
                a = agents[i]
                bus.broadcast(a.index, a.auction_bid(ledger.price, eps))
            best: dict[int, tuple[int, int]] = {}
            for sender, (j, b) in bus.deliver():  # every agent applies the same rule: highest bid wins
                if j not in best or b > best[j][0] or (b == best[j][0] and sender < best[j][1]):
                    best[j] = (b, sender)
            for j, (b, winner) in best.items():
                prev = int(ledger.owner[j])
                if prev >= 0:
                    ledger.goal_of[prev] = -1
                ledger.owner[j] = winner
                ledger.goal_of[winner] = j
                ledger.price[j] = b
        if eps == 1:
            return ledger.goal_of.copy()
        eps = max(1, eps // 4)


def auction(D: np.ndarray, eps: float | None = None) -> ProtocolResult:
    """Bertsekas' auction for the minimum-sum assignment of ``D`` (agents x goals, rows <= cols).

    ``eps`` (in distance units) defaults to ``1/(k+1)``, which makes the result
    exactly min-sum for integer distances; a given ``eps`` is rounded down to
    ``1/ceil(1/eps)``. Unreachable pairs cost more than any complete assignment,
    so an infeasible matrix gives ``feasible=False``. Returns
    ``(assignment, messages, rounds)``: one message per bid.
    """
    agents = _agents(D)
    n = len(agents)
    n_goals = int(np.asarray(D).shape[1])  # _agents checked that D is 2-D
    if eps is None:
        scale = n + 1
    else:
        if not eps > 0:
            raise ValueError("eps must be > 0")
        scale = max(1, int(np.ceil(1.0 / eps)))
    bus = Bus()
    _, big = _bounds(agents, bus)
    for a in agents:
        a.use_costs(big)
    goal_of = _run_auction(agents, n_goals, bus, scale)
    return ProtocolResult(_result(D, goal_of, "auction"), bus.messages, bus.rounds)


def cbaa(D: np.ndarray) -> ProtocolResult:
    """Consensus-based auction (single assignment) over ``D``; ``(assignment, messages, rounds)``.

    Score of agent i for goal j is ``top - cost_ij`` (``top`` exceeds every
    cost, unreachable pairs cost a large penalty, so every score is positive and
    every agent ends with a goal). One message per bid; a round is one bid
    exchange plus the max-consensus; the protocol stops after a round with no
    bid.
    """
    agents = _agents(D)
    n = len(agents)
    n_goals = int(np.asarray(D).shape[1])
    bus = Bus()
    _, big = _bounds(agents, bus)
    for a in agents:
        a.use_costs(big)
    top = big + 1
    ledger = Ledger.empty(n, n_goals)  # price = winning bid (0 = none), owner = winner
    while True:
        sent = bus.messages
        for i in np.flatnonzero(ledger.goal_of < 0).tolist():
            a = agents[i]
            bid = a.cbaa_bid(ledger.price, ledger.owner, top)
            if bid is not None:
                bus.broadcast(a.index, bid)
        if bus.messages == sent:  # nobody can (or needs to) bid: every agent knows it is over
            break
        received = bus.deliver()
        # max-consensus on every goal's winning bid; ties go to the lower agent number
        for sender, (j, score) in received:
            cur, who = int(ledger.price[j]), int(ledger.owner[j])
            if score > cur or (score == cur and (who < 0 or sender < who)):
                if who >= 0:
                    ledger.goal_of[who] = -1
                ledger.price[j] = score
                ledger.owner[j] = sender
                ledger.goal_of[sender] = j
    return ProtocolResult(_result(D, ledger.goal_of.copy(), "cbaa"), bus.messages, bus.rounds)


def bottleneck(D: np.ndarray) -> ProtocolResult:
    """Decentralized min-max assignment, ties by min-sum (same makespan and sum as ``optimal``).

    Returns ``(assignment, messages, rounds)``; see the module docstring for
    the protocol.
    """
    agents = _agents(D)
    n = len(agents)
    n_goals = int(np.asarray(D).shape[1])
    bus = Bus()
    if n == 0:
        return ProtocolResult(Assignment(np.zeros(0, dtype=np.int64), 0, 0, True, "bottleneck"), 0, 0)
    scale = n + 1

    def exchange(values: list[int]) -> list[int]:
        for a, v in zip(agents, values, strict=True):
            bus.broadcast(a.index, v)
        return [int(v) for _, v in bus.deliver()]

    # Lower bound: every agent needs some goal -> max over agents of their row minimum
    # (the same round gives the penalty for forbidden pairs, from the row maxima).
    lb, big = _bounds(agents, bus)

    # Upper bound: a min-sum auction over reachable pairs; each agent then broadcasts the
    # distance it won. Its makespan bounds the optimum, and it is already min-sum among the
    # assignments within that makespan.
    for a in agents:
        a.use_costs(big)
    best = _run_auction(agents, n_goals, bus, scale)
    won = exchange([a.reported_cost(int(best[a.index])) for a in agents])
    if max(won) >= big or lb < 0:
        return ProtocolResult(_result(D, best, "bottleneck"), bus.messages, bus.rounds)
    ub = hi = max(won)

    # Bisect the threshold with feasibility auctions: each agent marks the goals of its own row
    # beyond t as cost 1 (others 0); the restricted problem is feasible iff the exact min-sum
    # auction uses no cost-1 goal. Each agent broadcasts the distance it won, or -1 for a
    # goal beyond t, so all learn feasibility and the achieved makespan.
    lo = lb
    while lo < hi:
        mid = (lo + hi) // 2
        for a in agents:
            a.use_threshold(mid)
        goal_of = _run_auction(agents, n_goals, bus, scale)
        won = exchange([int(a.row[g]) if a.within(g := int(goal_of[a.index]), mid) else -1 for a in agents])
        if min(won) < 0:
            lo = mid + 1
        else:
            hi = max(won)
    if hi < ub:
        # Ties by min-sum: one more auction on the rows restricted to the agreed threshold.
        for a in agents:
            a.use_costs(big, hi)
        best = _run_auction(agents, n_goals, bus, scale)
    return ProtocolResult(_result(D, best, "bottleneck"), bus.messages, bus.rounds)


# ---------------------------------------------------------------------------------------
# Policies
# ---------------------------------------------------------------------------------------


class _ProtocolPolicy(Policy):
    """Runs a message-passing protocol over the active agents' own rows; own goal first."""

    def __init__(self, information: Information = "restricted") -> None:
        # Always restricted: the agents of these protocols never see the team matrix.
        super().__init__("restricted")

    def protocol(self, D: np.ndarray) -> ProtocolResult:
        raise NotImplementedError

    def start(self, ctx: EpisodeContext) -> None:
        super().start(ctx)
        self._cache: tuple[tuple[int, bytes], dict[int, int]] | None = None

    def snapshot(self) -> Any:
        return super().snapshot(), self._cache

    def restore(self, saved: Any) -> None:
        super().restore(saved[0])
        self._cache = saved[1]

    def _won(self, view: AgentView) -> dict[int, int]:
        st = view.state
        key = st.key()
        if self._cache is None or self._cache[0] != key:
            agents = st.active_agents
            # Each agent contributes only its own row (what it can observe itself).
            rows = [AgentView(i, st, "restricted").own_distances() for i in agents]
            D = np.asarray(rows, dtype=np.int64).reshape(len(agents), len(st.remaining))
            res = self.protocol(with_idle(D))  # more agents than goals (a dynamic world): some idle
            self.count(MESSAGES, res.messages)
            self.count(ROUNDS, res.rounds)
            self.count("protocol_runs", 1)
            won = {i: int(g) for i, g in zip(agents, res.assignment.goal_of.tolist(), strict=True)}
            self._cache = (key, won)
        return self._cache[1]

    def rank(self, view: AgentView) -> Ranking:
        col = self._won(view).get(view.index, -1)
        if col >= len(view.remaining):  # an idle column: no goal, stand
            return Ranking([])
        if col < 0:
            return Ranking(view.by_distance())
        return Ranking(view.own_first(view.remaining[col]))


class AuctionPolicy(_ProtocolPolicy):
    """Bertsekas auction (min-sum) under restricted information."""

    name = "auction"

    def protocol(self, D: np.ndarray) -> ProtocolResult:
        return auction(D)


class CBAAPolicy(_ProtocolPolicy):
    """Consensus-based auction (CBAA) under restricted information."""

    name = "cbaa"

    def protocol(self, D: np.ndarray) -> ProtocolResult:
        return cbaa(D)


class BottleneckPolicy(_ProtocolPolicy):
    """Decentralized min-max (bottleneck) assignment under restricted information."""

    name = "bottleneck"

    def protocol(self, D: np.ndarray) -> ProtocolResult:
        return bottleneck(D)
