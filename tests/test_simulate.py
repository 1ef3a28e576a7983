"""Execution models on hand-computed cases, and the reference rules against a plain re-implementation."""

from __future__ import annotations

from collections import deque

import numpy as np
import pytest

from goalassign import StrategySpec, generate, run_strategy
from goalassign.distance import Distances
from goalassign.execution import EpisodeOptions, EpisodeResult, run_episode
from goalassign.policies.base import AgentView, Policy, Ranking
from goalassign.world import Scenario

A, B = 0, 1


class Fixed(Policy):
    """Agent i ranks ``order[i]`` (goals not yet claimed only)."""

    name = "fixed"

    def __init__(self, order: list[list[int]]) -> None:
        super().__init__()
        self.order = order

    def rank(self, view: AgentView) -> Ranking:
        return Ranking([g for g in self.order[view.index] if g in view.remaining])


def greedy(sc: Scenario, record_steps: bool = False, **kw: object) -> EpisodeResult:
    spec = StrategySpec(policy="greedy", **kw)  # type: ignore[arg-type]
    return run_strategy(sc, spec, record_steps=record_steps)


def test_occupied_cell_blocks_and_vacated_cell_cannot_be_followed() -> None:
    # 3x3, agent 1 at (0,0), agent 2 at (0,1); A at (0,2), B at (2,1).
    sc = Scenario.from_cells(3, [[0, 0], [0, 1]], [[0, 2], [2, 1]])
    r = greedy(sc, record_steps=True)
    # t=0: 1 -> A, 2 -> B. Step 1: 1's best cell (0,1) is occupied at the start of the step (2 is
    # leaving it), so 1 goes up, although that is farther from A. t=1 re-rank: 1 -> B, 2 -> A.
    assert r.paths == [[(0, 0), (1, 0), (2, 0), (2, 1)], [(0, 1), (1, 1), (0, 1), (0, 2)]]
    assert r.steps[1].to_row()["targets"] == {"1": "B", "2": "A"}
    assert (r.makespan, r.failed, r.collisions) == (3, False, 0)
    assert r.arrivals == [3, 3] and r.finished_on == [B, A]
    assert r.initial_targets == [A, B] and r.static_makespan == 2 and r.optimal_makespan == 2
    assert r.sum_of_costs == 6


def plus_world() -> Scenario:
    # A plus sign: centre (1,1) and four arms; agents on the left and right arms, A below, B above.
    return Scenario.from_cells(3, [[1, 0], [1, 2]], [[0, 1], [2, 1]], [[0, 0], [0, 2], [2, 0], [2, 2]])


def test_same_cell_collision_higher_index_stays() -> None:
    r = greedy(plus_world())
    # Step 1: both propose the centre; agent 2 stays (one collision). Step 2: agent 1 goes down to
    # A and finishes; agent 2 is boxed in (centre occupied, obstacles around) and stays.
    assert r.paths[0] == [(1, 0), (1, 1), (0, 1)]
    assert r.paths[1] == [(1, 2), (1, 2), (1, 2), (1, 1), (2, 1)]
    assert (r.makespan, r.collisions, r.arrivals, r.finished_on) == (4, 1, [2, 4], [A, B])


def test_strict_on_the_same_world() -> None:
    r = run_strategy(plus_world(), StrategySpec(policy="greedy", execution="strict"))
    # Agent 2 waits once, then follows agent 1 into the centre as it leaves (allowed in strict).
    assert r.paths[1] == [(1, 2), (1, 2), (1, 1), (2, 1)]
    assert (r.makespan, r.collisions, r.failed) == (3, 1, False)


def corridor() -> Scenario:
    # Row 0 of a 4x4 grid is a corridor: agents at (0,1) and (0,2), A at (0,3), B at (0,0).
    obstacles = [[r, c] for r in range(1, 4) for c in range(4)]
    return Scenario.from_cells(4, [[0, 1], [0, 2]], [[0, 3], [0, 0]], obstacles)


def test_blocked_agents_finish_on_each_others_goals() -> None:
    sc = corridor()
    for ranking in ("once", "every-step"):
        r = run_episode(sc, Fixed([[A, B], [B, A]]), ranking=ranking)  # type: ignore[arg-type]
        # Each one's way to its target is occupied, so each steps the other way (farther from its
        # target) onto the other's goal, which is unclaimed: both finish at t=1.
        assert r.paths == [[(0, 1), (0, 0)], [(0, 2), (0, 3)]]
        assert (r.makespan, r.failed, r.finished_on, r.arrivals) == (1, False, [B, A], [1, 1])


def test_goal_stealing_in_the_open() -> None:
    # 4x4, no obstacles. Agent 1 targets A at (0,3); its path crosses B at (0,2), agent 2's target.
    sc = Scenario.from_cells(4, [[0, 0], [3, 0]], [[0, 3], [0, 2]])
    # Rank once, the reference rule (lost_target="stand"): once agent 1 claims B, agent 2 has no target
    # and stands still for the rest of the run.
    r = run_episode(sc, Fixed([[A, B], [B, A]]), ranking="once")
    assert r.paths[0] == [(0, 0), (0, 1), (0, 2)] and r.finished_on[0] == B and r.arrivals[0] == 2
    assert r.failed and r.makespan == 100 and r.finished_on[1] is None
    assert r.paths[1][:3] == [(3, 0), (2, 0), (1, 0)] and set(r.paths[1][2:]) == {(1, 0)} and len(r.paths[1]) == 101
    # lost_target="walk" (goalassign 0.1): agent 2 reaches the claimed B, then oscillates (it moves even
    # when every neighbour is farther).
    r = run_episode(sc, Fixed([[A, B], [B, A]]), ranking="once", lost_target="walk")
    assert r.failed and r.makespan == 100 and r.finished_on[1] is None
    assert r.paths[1][:6] == [(3, 0), (2, 0), (1, 0), (0, 0), (0, 1), (0, 2)]
    assert len(r.paths[1]) == 101 and set(r.paths[1][5:]) == {(0, 2), (1, 2)}
    every = run_episode(sc, Fixed([[A, B], [B, A]]), ranking="every-step")
    assert not every.failed and every.finished_on == [B, A]  # re-ranking recovers


def test_boxed_in_agent_and_step_limit() -> None:
    # Agent 1 at (0,0) is walled in by obstacles: it can never move; agent 2 finishes at once.
    sc = Scenario.from_cells(3, [[0, 0], [2, 2]], [[1, 1], [2, 1]], [[0, 1], [1, 0]])
    r = greedy(sc)
    assert r.failed and r.makespan == 100 and r.arrivals == [None, 1]
    assert set(r.paths[0]) == {(0, 0)} and len(r.paths[0]) == 101
    assert r.optimal_makespan is None and r.static_makespan is None  # unreachable, recorded
    short = greedy(sc, max_steps=7)
    assert short.failed and short.makespan == 7 and len(short.paths[0]) == 8
    static = run_strategy(sc, StrategySpec(policy="greedy", execution="static"))
    assert static.failed and static.makespan == 100 and static.arrivals == [None, 1]
    strict = run_strategy(sc, StrategySpec(policy="greedy", execution="strict", max_steps=9))
    assert strict.failed and strict.makespan == 9


def test_an_unreachable_target_leaves_the_agent_standing() -> None:
    # Goal A at (2,2) is walled in by (1,2) and (2,1). Agent 1 takes B (the only goal it can reach) and walks
    # up, then right. Agent 2 at (0,2) is left with A, which it cannot reach from its one free neighbour (0,1):
    # it stands (the reference rule) instead of wandering there. The compiled kernel and the Python loop agree.
    sc = Scenario.from_cells(3, [[0, 0], [0, 2]], [[2, 2], [1, 1]], [[1, 2], [2, 1]])
    from goalassign.execution import kernel as simkernel

    for compiled in (True, False):
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(simkernel, "ENABLED", compiled)
            r = greedy(sc, max_steps=6)
        assert r.failed and r.makespan == 6 and r.arrivals == [2, None], compiled
        assert r.paths[0] == [(0, 0), (1, 0), (1, 1)] and r.finished_on[0] == 1, compiled
        assert r.paths[1] == [(0, 2)] * 7, compiled


def test_strict_swap_deadlock() -> None:
    r = run_episode(corridor(), Fixed([[A, B], [B, A]]), execution="strict", max_steps=12)
    assert r.failed and r.makespan == 12 and r.arrivals == [None, None]
    assert r.paths == [[(0, 1)] * 13, [(0, 2)] * 13] and r.collisions > 0


def test_static_model() -> None:
    sc = Scenario.from_cells(3, [[0, 0], [0, 1]], [[0, 2], [2, 1]])
    r = run_strategy(sc, "optimal")
    assert r.execution == "static" and r.makespan == 2 and r.sum_of_costs == 4
    assert r.arrivals == [2, 2] and r.finished_on == [A, B]
    for i, g in enumerate(r.finished_on):
        assert len(r.paths[i]) == r.arrivals[i] + 1 and r.paths[i][-1] == tuple(sc.goals[g])


def test_result_json_shape() -> None:
    r = greedy(plus_world())
    j = r.to_json(paths=True)
    assert j["assignment"] == {"1": "A", "2": "B"} and j["finished_on"] == {"1": "A", "2": "B"}
    assert j["arrivals"] == {"1": 2, "2": 4} and j["paths"]["2"][1] == [1, 2]
    assert {"makespan", "failed", "collisions", "static_makespan", "optimal_makespan"} <= set(j)


def test_option_errors() -> None:
    sc = plus_world()
    for kw in ({"execution": "x"}, {"ranking": "x"}, {"protocol": "x"}, {"max_steps": 0},
               {"navigation": "llm", "execution": "static"}):
        with pytest.raises(ValueError):
            run_episode(sc, Fixed([[A, B], [B, A]]), **kw)  # type: ignore[arg-type]
        with pytest.raises(ValueError):  # the options are checked where they are built, before any episode
            EpisodeOptions(**kw)  # type: ignore[arg-type]


# --- the reference rules, re-implemented plainly from the rules in docs/semantics.md ---------------


def _bfs(sc: Scenario, goal: tuple[int, int]) -> dict[tuple[int, int], int]:
    obstacles = {tuple(c) for c in sc.obstacle_cells}
    dist = {goal: 0}
    queue = deque([goal])
    while queue:
        r, c = queue.popleft()
        for dr, dc in ((1, 0), (-1, 0), (0, -1), (0, 1)):
            cell = (r + dr, c + dc)
            if 0 <= cell[0] < sc.size and 0 <= cell[1] < sc.size and cell not in obstacles and cell not in dist:
                dist[cell] = dist[(r, c)] + 1
                queue.append(cell)
    return dist


def plain_greedy(sc: Scenario, every_step: bool = True, max_steps: int = 100,
                 lost_target: str = "stand") -> tuple[int, int]:
    far = 10**9
    goals = [tuple(g) for g in sc.goals.tolist()]
    obstacles = {tuple(c) for c in sc.obstacle_cells}
    fields = [_bfs(sc, g) for g in goals]
    pos = [tuple(a) for a in sc.agents.tolist()]
    active, unclaimed, target = set(range(sc.k)), set(range(sc.k)), [-1] * sc.k

    def rank_and_resolve() -> None:
        taken: set[int] = set()
        for i in sorted(active):
            ranking = sorted(unclaimed, key=lambda g: (fields[g].get(pos[i], far), g))
            target[i] = next((g for g in ranking if g not in taken), -1)
            taken.add(target[i])

    rank_and_resolve()
    t = collisions = 0
    while active and t < max_steps:
        if t and every_step:
            rank_and_resolve()
        occupied = {pos[i] for i in active}
        proposal = {}
        for i in sorted(active):
            free = []
            for dr, dc in ((1, 0), (-1, 0), (0, -1), (0, 1)):
                cell = (pos[i][0] + dr, pos[i][1] + dc)
                if (0 <= cell[0] < sc.size and 0 <= cell[1] < sc.size and cell not in obstacles
                        and cell not in occupied and cell in fields[target[i]]):  # target reachable from it
                    free.append((fields[target[i]][cell], len(free), cell))
            if target[i] >= 0 and free:
                proposal[i] = min(free)[2]
        moved: set[tuple[int, int]] = set()
        for i in sorted(proposal):
            if proposal[i] in moved:
                collisions += 1
            else:
                moved.add(proposal[i])
                pos[i] = proposal[i]
        t += 1
        for i in sorted(active):
            g = next((g for g in unclaimed if goals[g] == pos[i]), None)
            if g is not None:
                active.discard(i)
                unclaimed.discard(g)
        if not every_step and lost_target == "stand":  # rank once: a claimed target is lost for good
            for i in active:
                if target[i] not in unclaimed:
                    target[i] = -1
    return (max_steps if active else t), collisions


@pytest.mark.parametrize("preset", ["paper", "paper-large", "dense"])
def test_reference_matches_plain_reimplementation(preset: str) -> None:
    worlds = generate(preset, 120, seed=17).scenarios
    for sc in worlds:
        d = Distances(sc)
        for every, lost in ((True, "stand"), (False, "stand"), (False, "walk")):
            spec = StrategySpec(policy="greedy", ranking="every-step" if every else "once", lost_target=lost)
            r = run_strategy(sc, spec, distances=d)
            assert (r.makespan, r.collisions) == plain_greedy(sc, every, lost_target=lost), (sc.to_dict(), every)


def test_reference_is_deterministic_and_paths_are_legal() -> None:
    for sc in generate("paper-large", 20, seed=3).scenarios:
        a, b = greedy(sc), greedy(sc)
        assert a.paths == b.paths and a.makespan == b.makespan
        for path in a.paths:
            for (r0, c0), (r1, c1) in zip(path, path[1:], strict=False):
                assert abs(r0 - r1) + abs(c0 - c1) <= 1 and not sc.obstacles[r1, c1]
        for t in range(1, a.makespan + 1):  # no two active agents ever share a cell
            cells = [p[t] for i, p in enumerate(a.paths) if len(p) > t and (a.arrivals[i] or 10**9) >= t]
            assert len(cells) == len(set(cells))
        assert np.all(np.array([len(p) for p in a.paths]) <= a.makespan + 1)


def test_big_grids_read_fields_from_their_arrays(monkeypatch: pytest.MonkeyPatch) -> None:
    """Above LIST_MAX_CELLS the step loops read the numpy fields directly (no 600 MB nested-list copy
    per goal on a 4096x4096 grid): same episodes, world by world."""
    from goalassign.execution.episode import Grid

    worlds = generate("paper", 40, seed=5).scenarios
    specs = [StrategySpec(policy="greedy", ranking=r, execution=e) for r in ("every-step", "once")
             for e in ("reference", "strict")]

    def outcomes() -> list[tuple[object, ...]]:
        return [(r.makespan, r.collisions, r.paths, r.finished_on)
                for sc in worlds for s in specs
                for r in [run_strategy(sc, s, distances=Distances(sc), record_steps=True)]]

    lists = outcomes()
    monkeypatch.setattr(Grid, "LIST_MAX_CELLS", 0)
    assert outcomes() == lists
