"""Classical ranking policies: greedy, random, and decentralized exact solvers."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from .. import solvers
from ..distance import UNREACHABLE
from .base import AgentView, EpisodeContext, Policy, Ranking


class Greedy(Policy):
    """Rank goals by current BFS distance, ties by goal letter (the paper's baseline)."""

    name = "greedy"

    #: Below this many agents x goals per step, per-agent ranking (plain Python) is faster.
    VECTOR_MIN = 4096

    def rank(self, view: AgentView) -> Ranking:
        return Ranking(view.by_distance())

    def rank_many(self, views: Sequence[AgentView]) -> list[Ranking]:
        """Same rankings as :meth:`rank`, computed for all agents of a step at once.

        One argsort of the (goals x agents) distance block on the unique key
        ``distance * G + goal`` (unreachable above every distance), i.e. the
        (distance, letter) order of :meth:`AgentView.by_distance`.
        """
        if not views:
            return []
        st = views[0].state
        goals = np.asarray(st.remaining, dtype=np.int64)
        if len(views) * goals.size < self.VECTOR_MIN or any(v.state is not st for v in views):
            return [self.rank(v) for v in views]
        idx = np.fromiter((v.index for v in views), dtype=np.int64, count=len(views))
        pos = st.positions[idx]
        d = st.distances.fields[goals[:, None], pos[:, 0], pos[:, 1]].astype(np.int64)  # (goals, agents)
        far = int(d.max()) + 1
        key = np.where(d == UNREACHABLE, far, d) * (int(goals.max()) + 1) + goals[:, None]
        ranked = goals[np.argsort(key, axis=0)]
        return [Ranking(col) for col in ranked.T.tolist()]


class RandomPolicy(Policy):
    """A seeded uniformly random permutation of the remaining goals.

    Serial dictatorship over independent uniform rankings gives a uniformly
    random assignment, which is the paper's Random row. The stream is derived
    from the episode seed and the agent index only, so results do not depend
    on the order agents are asked in.
    """

    name = "random"

    def start(self, ctx: EpisodeContext) -> None:
        super().start(ctx)
        self._calls: dict[int, int] = {}

    def snapshot(self) -> Any:
        return super().snapshot(), dict(self._calls)

    def restore(self, saved: Any) -> None:
        super().restore(saved[0])
        self._calls = dict(saved[1])

    def rank(self, view: AgentView) -> Ranking:
        assert self.ctx is not None
        n = self._calls.get(view.index, 0)
        self._calls[view.index] = n + 1
        rng = np.random.Generator(
            np.random.PCG64(np.random.SeedSequence([self.ctx.seed, view.index, n]))
        )
        goals = list(view.remaining)
        return Ranking([goals[i] for i in rng.permutation(len(goals))])


class SolverPolicy(Policy):
    """Decentralized use of a centralized solver.

    Each agent solves the same deterministic problem from the shared state
    (active agents x remaining goals, current positions), ranks its own goal
    first and the rest by distance. With full observability every agent gets
    the same solution, so index-priority resolution reproduces it exactly: the
    optimum with no negotiation. The solution is computed once per state and
    shared between the agents of a step (a pure cache: each agent would compute
    the same thing).
    """

    solver: Callable[[np.ndarray], solvers.Assignment] = staticmethod(solvers.optimal)

    def start(self, ctx: EpisodeContext) -> None:
        super().start(ctx)
        self._cache: tuple[tuple[int, bytes], np.ndarray] | None = None

    def snapshot(self) -> Any:
        return super().snapshot(), self._cache

    def restore(self, saved: Any) -> None:
        super().restore(saved[0])
        self._cache = saved[1]

    def _solution(self, view: AgentView) -> np.ndarray:
        key = view.state.key()
        if self._cache is None or self._cache[0] != key:
            self._cache = (key, type(self).solver(with_idle(view.team_matrix())).goal_of)
        return self._cache[1]

    def rank(self, view: AgentView) -> Ranking:
        goal_of = self._solution(view)
        col = int(goal_of[view.row_in_team()])
        if col >= len(view.remaining):  # an idle column (more agents than goals): no goal, stand
            return Ranking([])
        if col < 0:  # infeasible state: fall back to distance order
            return Ranking(view.by_distance())
        return Ranking(view.own_first(view.remaining[col]))


def with_idle(matrix: np.ndarray) -> np.ndarray:
    """``matrix`` (agents x goals) with a 0-cost "idle" column per agent beyond the goal count.

    Only a dynamic world (:mod:`goalassign.execution.changes`) has more agents than goals; there the
    solvers then pick which agents serve the goals (min-max or min-sum over the real pairs) and
    the rest idle. A matrix with enough goals is returned unchanged.
    """
    idle = matrix.shape[0] - matrix.shape[1]
    if idle <= 0:
        return matrix
    return np.hstack([matrix, np.zeros((matrix.shape[0], idle), dtype=matrix.dtype)])


class OptimalPolicy(SolverPolicy):
    name = "optimal"
    solver = staticmethod(solvers.optimal)


class MinSumPolicy(SolverPolicy):
    name = "min-sum"
    solver = staticmethod(solvers.min_sum)
