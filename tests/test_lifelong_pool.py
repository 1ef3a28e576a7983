"""Lifelong episodes on task pools: no conflict on any step, the pool rule, the schedulers, the stats, the seed."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from goalassign.distance import Distances
from goalassign.generate import generate_one, get_preset
from goalassign.lifelong import (
    SCHEDULERS,
    LifelongOptions,
    LifelongRun,
    count_conflicts,
    protocol_schedule,
    run_lifelong,
    schedule,
    serial_grouped,
)
from goalassign.lorr import load_lorr
from goalassign.pibt import neighbour_table
from goalassign.solvers import min_sum, optimal
from goalassign.tasks import TaskSet, with_tasks
from goalassign.world import Scenario, ScenarioError

DATA = Path(__file__).parent / "data" / "lorr"
MAZE = DATA / "maze.domain" / "maze-example_40.json"
RANDOM = DATA / "random.domain" / "random-example_400.json"


def independent_check(pos: np.ndarray, nxt: np.ndarray, nbr: np.ndarray) -> None:
    """No two agents on one cell, no two trading cells, every move a stay or to a free neighbour."""
    assert len(set(nxt.tolist())) == len(nxt)
    at = {p: i for i, p in enumerate(pos.tolist())}
    for i, (a, b) in enumerate(zip(pos.tolist(), nxt.tolist(), strict=True)):
        assert a == b or b in nbr[a].tolist()
        j = at.get(b)
        assert j is None or j == i or nxt[j] != a


@pytest.mark.parametrize("scheduler", SCHEDULERS)
def test_every_step_is_conflict_free_and_the_pool_holds(scheduler: str) -> None:
    sc = load_lorr(RANDOM, team_size=120)  # 120 robots of the random-64 problem, pool 180
    run = LifelongRun(sc, LifelongOptions(horizon=150, scheduler=scheduler, seed=1))
    pool = run.tasks.pool
    for _ in range(150):
        before = run.pos.copy()
        run.step()
        independent_check(before, run.pos, run.nbr)
        running = int((run.task_of >= 0).sum())
        open_ = int(run.pool.open_tasks().size)
        assert running + open_ == min(pool, run.tasks.count - run.finished)  # the closed loop
        assert run.pool.revealed == min(run.tasks.count, pool + run.finished)
    st = run.stats()
    assert st.conflicts == 0 and st.fallbacks == 0 and st.reassignments == 0
    assert (st.messages > 0 and st.message_rounds > 0) == (scheduler in ("auction", "cbaa"))
    assert st.tasks_finished > 20 and st.errands_finished >= 2 * st.tasks_finished
    assert st.throughput == st.tasks_finished / 150
    assert st.service_mean is not None and st.service_max is not None and 1 <= st.service_mean <= st.service_max <= 150
    assert st.idle_agent_steps == 0  # 180 open tasks for 120 robots: nobody waits for work
    assert "not modelled: agentCounter=3" in st.notes and st.step_ms_max >= st.step_ms_mean > 0


def test_the_same_seed_gives_the_same_episode() -> None:
    sc = load_lorr(MAZE)
    a = run_lifelong(sc, LifelongOptions(horizon=120, seed=3)).to_dict()
    b = run_lifelong(sc, LifelongOptions(horizon=120, seed=3)).to_dict()
    for d in (a, b):
        for key in ("step_ms_mean", "step_ms_max", "wall_s", "field_cache"):
            d.pop(key)
    assert a == b


def test_a_short_list_runs_out_and_agents_idle() -> None:
    sc = load_lorr(MAZE)
    st = run_lifelong(sc, LifelongOptions(horizon=600, scheduler="greedy"))
    assert st.tasks_finished == 160 and st.errands_finished == 320  # every task of the file is done
    assert st.idle_agent_steps > 0 and st.conflicts == 0


def test_tasks_may_share_cells_and_repeat_one() -> None:
    blocked = np.zeros((5, 5), dtype=bool)
    blocked[2, 1:4] = True
    sc = Scenario(5, np.array([[0, 0], [4, 4]]), np.array([[0, 4], [4, 0]]), blocked)
    same = [(0, 4), (4, 0)]
    tasks = TaskSet.from_tasks([same, same, [(0, 4), (0, 4), (4, 0)], same, [(4, 0)]], pool=2)
    st = run_lifelong(with_tasks(sc, tasks), LifelongOptions(horizon=80, scheduler="lorr-greedy"))
    assert st.tasks_finished == 5 and st.errands_finished == 10 and st.conflicts == 0


def test_greedy_at_step_zero_is_the_papers_serial_rule() -> None:
    """One task of one errand per goal: greedy's first assignment is serial dictatorship on Distances."""
    for i in range(30):
        sc, _ = generate_one(get_preset("paper"), 0, i)
        tasks = TaskSet.from_tasks([[tuple(g)] for g in sc.goals.tolist()], pool=sc.k)
        run = LifelongRun(with_tasks(sc, tasks), LifelongOptions(horizon=1, scheduler="greedy"))
        run.step()
        m = Distances(sc).matrix
        taken: set[int] = set()
        expected = []
        for a in range(sc.k):  # agent 1 first, the nearest free goal, ties by letter
            g = min((int(m[a, g]), g) for g in range(sc.k) if g not in taken and m[a, g] >= 0)[1]
            taken.add(g)
            expected.append(g)
        finished_now = run.task_of < 0  # an agent next to its goal may be done after one step
        assert all(f or t == e for f, t, e in zip(finished_now, run.task_of.tolist(), expected, strict=True))
        assert run.finished == int(finished_now.sum())


def test_schedulers_on_matrices() -> None:
    rng = np.random.default_rng(0)
    for _ in range(50):
        a, o = int(rng.integers(1, 7)), int(rng.integers(1, 7))
        whole = rng.integers(0, 30, size=(a, o))
        first = whole - rng.integers(0, 5, size=(a, o)).clip(max=whole)
        greedy, _ = schedule("greedy", first, whole)
        lorr, _ = schedule("lorr-greedy", first, whole)
        opt, exact = schedule("optimal", first, whole)
        ms, _ = schedule("min-sum", first, whole)
        pairs = min(a, o)
        for col in (greedy, lorr, opt, ms):
            got = col[col >= 0]
            assert len(got) == pairs and len(set(got.tolist())) == pairs
        assert exact

        def cost(col: np.ndarray, whole: np.ndarray = whole) -> tuple[int, int]:
            v = whole[np.flatnonzero(col >= 0), col[col >= 0]]
            return int(v.max()), int(v.sum())

        ref = optimal(whole if a <= o else whole.T)
        assert cost(opt)[0] == ref.makespan and cost(opt)[0] <= min(cost(lorr)[0], cost(ms)[0])
        assert cost(ms)[1] == min_sum(whole if a <= o else whole.T).sum_of_costs <= cost(lorr)[1]
        row0 = int(np.argmin(whole[0]))
        assert lorr[0] == row0  # agent 1 takes its cheapest task first
    unreachable = np.array([[-1, -1], [3, -1]])
    col, exact = schedule("optimal", unreachable, unreachable)
    assert not exact and col.tolist() == [-1, 0]  # no complete matching: lorr-greedy, counted as a fallback


def test_count_conflicts_sees_each_kind() -> None:
    nbr = neighbour_table(np.zeros((1, 4), dtype=bool))  # cells 0 1 2 3 in a row
    pos = np.array([0, 1, 3])
    assert count_conflicts(pos, np.array([1, 2, 3]), nbr) == 0  # a chain moving right
    assert count_conflicts(pos, np.array([1, 0, 3]), nbr) == 1  # 0 and 1 swap
    assert count_conflicts(pos, np.array([0, 2, 2]), nbr) == 1  # two on cell 2
    assert count_conflicts(pos, np.array([2, 1, 3]), nbr) == 1  # a jump of two cells


def test_a_scenario_without_tasks_is_refused() -> None:
    sc, _ = generate_one(get_preset("paper"), 0, 0)
    with pytest.raises(ScenarioError, match="no task list"):
        LifelongRun(sc, LifelongOptions())
    with pytest.raises(ValueError, match="unknown scheduler"):
        LifelongOptions(scheduler="nope")  # type: ignore[arg-type]


def test_costs_are_the_summed_bfs_chain() -> None:
    """Whole cost = BFS agent -> errand 1 -> ... -> last, checked against distance_fields on every pair."""
    from goalassign.distance import distance_fields

    sc = load_lorr(RANDOM, team_size=30)
    rng = np.random.default_rng(5)
    free = np.argwhere(~sc.obstacles[:64, :64])
    tasks = TaskSet.from_tasks([[tuple(c) for c in free[rng.integers(0, len(free), size=rng.integers(1, 5))]]
                                for _ in range(40)], pool=40)
    run = LifelongRun(with_tasks(sc, tasks), LifelongOptions(scheduler="lorr-greedy"), tasks)
    agents = np.arange(sc.k)
    first, whole = run._costs(agents, run.pool.open_tasks())
    for j in range(tasks.count):
        chain = tasks.task(j)
        fields = distance_fields(sc.obstacles, chain)
        inner = sum(int(fields[e + 1][tuple(chain[e])]) for e in range(len(chain) - 1))
        to_first = fields[0][sc.agents[:, 0], sc.agents[:, 1]]
        assert first[:, j].tolist() == to_first.tolist()
        assert whole[:, j].tolist() == (to_first + inner).tolist()


@pytest.mark.parametrize("scheduler", ["lorr-greedy", "optimal"])
def test_until_pickup_reassigns_counts_and_stays_conflict_free(scheduler: str) -> None:
    sc = load_lorr(RANDOM, team_size=80)
    run = LifelongRun(sc, LifelongOptions(horizon=120, scheduler=scheduler, reassign="until-pickup"))
    for _ in range(120):
        before, held_before = run.pos.copy(), run.task_of.copy()
        picked = (run.task_of >= 0) & (run.errand > 0)
        run.step()
        independent_check(before, run.pos, run.nbr)
        # a task whose first errand was reached is never taken away
        assert ((run.task_of[picked] == held_before[picked]) | (run.task_of[picked] < 0)).all()
        running = run.task_of[run.task_of >= 0]
        assert len(set(running.tolist())) == len(running)  # one agent per task
        assert running.size + run.pool.open_tasks().size == min(run.tasks.pool, run.tasks.count - run.finished)
    st = run.stats()
    assert st.conflicts == 0 and st.reassignments > 0 and st.tasks_finished > 10


@pytest.mark.parametrize("scheduler", ["greedy", "lorr-greedy"])
def test_a_prohibitive_switch_penalty_is_never(scheduler: str) -> None:
    sc = load_lorr(RANDOM, team_size=60)  # pool 90 > 60 robots: an open task is always left for a free robot
    out = []
    for reassign in ("never", "until-pickup"):
        opts = LifelongOptions(horizon=100, scheduler=scheduler, reassign=reassign,  # type: ignore[arg-type]
                               switch_penalty=10**9)
        d = run_lifelong(sc, opts).to_dict()
        for key in ("step_ms_mean", "step_ms_max", "wall_s", "field_cache", "fields_computed"):
            d.pop(key)
        out.append(d)
    assert out[0] == out[1] and out[1]["reassignments"] == 0


def test_a_reassignment_by_hand() -> None:
    """A corridor of 11 cells, agents at columns 0 and 10; tasks at columns 5 and 9, then 1 and 2 revealed.

    lorr-greedy gives agent 1 the task at 5 and agent 2 the one at 9, done at step 1; the task at 1 appears.
    Never: agent 2 walks to 1 past agent 1 (the corridor is one cell wide), which finishes 5 at step 5; two tasks
    in 6 steps. Until-pickup: at step 2 agent 1, on column 1 and not at 5 yet, takes the new task (0 + 1 for
    the switch, against 4) and agent 2 takes the one at 5 (reassignment 1); agent 1 is done at once and takes
    column 2's task, and then, free again and first in order, takes the task at 5 back from agent 2
    (reassignment 2): all four tasks in 6 steps.
    """
    blocked = np.ones((12, 12), dtype=bool)
    blocked[0, :11] = False
    sc = Scenario(12, np.array([[0, 0], [0, 10]]), np.array([[0, 3], [0, 8]]), blocked)
    tasks = TaskSet.from_tasks([[(0, 5)], [(0, 9)], [(0, 1)], [(0, 2)]], pool=2)
    never = run_lifelong(with_tasks(sc, tasks), LifelongOptions(horizon=6, scheduler="lorr-greedy"))
    swap = run_lifelong(with_tasks(sc, tasks), LifelongOptions(horizon=6, scheduler="lorr-greedy",
                                                               reassign="until-pickup"))
    assert (never.tasks_finished, never.reassignments) == (2, 0)
    assert (swap.tasks_finished, swap.reassignments) == (4, 2)
    assert swap.conflicts == 0 and never.conflicts == 0


def test_auction_and_cbaa_on_matrices() -> None:
    rng = np.random.default_rng(1)
    for _ in range(30):
        a, o = int(rng.integers(1, 7)), int(rng.integers(1, 7))
        whole = rng.integers(0, 30, size=(a, o))
        for name in ("auction", "cbaa"):
            col, messages, rounds = protocol_schedule(name, whole)
            got = col[col >= 0]
            assert len(got) == min(a, o) and len(set(got.tolist())) == len(got)
            assert messages >= len(got) and rounds >= 1
            if name == "auction":  # Bertsekas' auction with these epsilons is exactly min-sum
                total = int(whole[np.flatnonzero(col >= 0), got].sum())
                assert total == min_sum(whole if a <= o else whole.T).sum_of_costs


def test_count_conflicts_equals_a_plain_count() -> None:
    rng = np.random.default_rng(4)
    nbr = neighbour_table(rng.random((6, 6)) < 0.2)
    free = np.flatnonzero((nbr >= 0).any(axis=1))
    for _ in range(300):
        n = int(rng.integers(1, min(12, free.size)))
        pos = rng.choice(free, size=n, replace=False)
        options = [[int(p), *[int(v) for v in nbr[p] if v >= 0]] for p in pos.tolist()]
        nxt = np.array([o[int(rng.integers(0, len(o)))] for o in options])
        if rng.random() < 0.2:
            nxt[int(rng.integers(0, n))] = int(rng.choice(free))  # now and then a jump
        p, q = pos.tolist(), nxt.tolist()
        vertex = n - len(set(q))
        swaps = sum(1 for i in range(n) for j in range(i + 1, n) if q[i] == p[j] and q[j] == p[i])
        illegal = sum(1 for a, b in zip(p, q, strict=True) if a != b and b not in nbr[a].tolist())
        assert count_conflicts(pos, nxt, nbr) == vertex + swaps + illegal


def test_serial_by_groups_equals_serial_on_the_matrix() -> None:
    rng = np.random.default_rng(11)
    for _ in range(400):
        g, a, o = int(rng.integers(1, 6)), int(rng.integers(1, 9)), int(rng.integers(1, 12))
        near = rng.integers(0, 6, size=(g, a))
        near[rng.random((g, a)) < 0.15] = -1
        group = rng.integers(0, g, size=o)
        inner = rng.integers(0, 4, size=o)
        inner[rng.random(o) < 0.15] = -1
        first = near[group].T
        whole = np.where((first < 0) | (inner[None, :] < 0), -1, first + inner[None, :])
        assert serial_grouped(near, group, inner).tolist() == schedule("lorr-greedy", first, whole)[0].tolist()
        assert serial_grouped(near, group, 0 * inner).tolist() == schedule("greedy", first, whole)[0].tolist()
