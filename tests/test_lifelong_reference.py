"""Lifelong episodes under the paper's reference rules: the step rule by hand, the refusal of mapf, and
exactness against today's greedy episode on the paper worlds (one task per goal, nothing revealed later)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from clihelp import one_line_error, run_main
from goalassign import StrategySpec, generate, run_strategy
from goalassign.lifelong import (
    LifelongOptions,
    LifelongRun,
    count_conflicts,
    reference_step,
    run_lifelong,
)
from goalassign.lorr import load_lorr
from goalassign.pibt import neighbour_table
from goalassign.tasks import TaskSet, with_tasks
from goalassign.world import Scenario

MAZE = Path(__file__).parent / "data" / "lorr" / "maze.domain" / "maze-example_40.json"


def _row(cells: int, target: int) -> np.ndarray:
    """The distance field of ``target`` on a corridor of ``cells`` cells."""
    return np.abs(np.arange(cells) - target)[None, :]


def test_reference_step_by_hand() -> None:
    nbr = neighbour_table(np.zeros((1, 6), dtype=bool))  # cells 0..5 in a row (up/down: none)
    dist = np.concatenate([_row(6, 5), _row(6, 0)])  # row 0: towards cell 5; row 1: towards cell 0
    # agents 0 and 1 both propose cell 2: agent 0 (lower number) wins, agent 1 stays (one collision)
    nxt, coll = reference_step(np.array([1, 3]), nbr, dist, np.array([0, 1]))
    assert nxt.tolist() == [2, 3] and coll == 1
    # a cell held at the start of the step is blocked even if its agent leaves (no following), so agent 0
    # takes its other neighbour, farther from its target
    nxt, coll = reference_step(np.array([1, 2]), nbr, dist, np.array([0, 0]))
    assert nxt.tolist() == [0, 3] and coll == 0
    # blocked ahead, the agent moves even to a farther cell (the free neighbour nearest its target)
    nxt, _ = reference_step(np.array([2, 3]), nbr, dist, np.array([0, 1]))
    assert nxt.tolist() == [1, 4]
    # an agent without a task is off the board: it stays, and does not block (the shared cell is a conflict)
    pos = np.array([1, 2])
    nxt, coll = reference_step(pos, nbr, dist, np.array([0, -1]))
    assert nxt.tolist() == [2, 2] and coll == 0 and count_conflicts(pos, nxt, nbr) == 1


def test_reference_step_ties_and_unreachable_neighbours() -> None:
    nbr = neighbour_table(np.zeros((3, 3), dtype=bool))  # row 0 at the bottom; cell = row * 3 + col
    centre = 4
    dist = np.zeros((2, 9), dtype=np.int16)  # row 0: every neighbour at distance 0, a four-way tie
    dist[1] = [-1, 5, -1, 9, 1, -1, -1, 5, -1]  # row 1: only left (3) and up/down (7, 1) reachable
    nxt, _ = reference_step(np.array([centre]), nbr, dist[:1], np.array([0]))
    assert nxt.tolist() == [7]  # up (row + 1) first on a tie, as in goalassign.world.MOVES
    nxt, _ = reference_step(np.array([centre]), nbr, dist, np.array([1]))
    assert nxt.tolist() == [7]  # up and down tie at 5; left (9) is farther; right (-1) never taken
    dist[1, [1, 3, 7]] = -1
    nxt, _ = reference_step(np.array([centre]), nbr, dist, np.array([1]))
    assert nxt.tolist() == [centre]  # no neighbour reaches the target: it stands


def _one_task_per_goal(world: Scenario) -> Scenario:
    tasks = TaskSet.from_tasks([[tuple(g)] for g in world.goals.tolist()], pool=len(world.goals))
    return with_tasks(world, tasks)


def test_one_task_per_goal_equals_todays_greedy_world_by_world() -> None:
    """Greedy with one errand per goal, every task revealed at step 0, the reference rules, a horizon of the
    step limit: the same assignment, the same arrival step for every agent, the same collisions, and the last
    finish at the makespan, as today's greedy (rank once, reference execution), world by world.

    The one rule of the paper's that a task pool does not take: an agent finishes on *any* unclaimed goal it
    stands on, so it may claim another agent's goal, which then (rank once) stands and fails the run. A task
    here is its agent's, so such a world is the one kind that differs; the test names each, and checks that it
    is exactly the worlds where the paper's episode had such a claim.
    """
    spec = StrategySpec(policy="greedy", ranking="once", execution="reference")
    claims, differ, failed = set(), set(), 0
    worlds = generate("paper", count=200, seed=0).scenarios
    for w, world in enumerate(worlds):
        ref = run_strategy(world, spec)
        run = LifelongRun(_one_task_per_goal(world), LifelongOptions(
            horizon=spec.max_steps, scheduler="greedy", execution="reference"))
        for _ in range(spec.max_steps):
            run.step()
        log = run.log()
        goal_of = [-1] * world.k
        arrival: list[int | None] = [None] * world.k
        for j, a in enumerate(log.agent.tolist()):
            goal_of[a] = j
            if log.finished[j] >= 0:
                arrival[a] = int(log.finished[j])
        if any(f is not None and f != t for f, t in zip(ref.finished_on, ref.initial_targets, strict=True)):
            claims.add(w)
        st = run.stats()
        done = [a for a in arrival if a is not None]
        same = (goal_of == list(ref.initial_targets) and arrival == list(ref.arrivals)
                and st.collisions == ref.collisions and st.execution == "reference"
                and (ref.failed or max(done) == ref.makespan)
                and ref.failed == (st.tasks_finished < world.k))
        if not same:
            differ.add(w)
        failed += ref.failed
    assert differ == claims, (sorted(differ), sorted(claims))
    assert len(claims) < 0.1 * len(worlds) and failed > len(claims)  # failures that are not claims match too


def test_reference_on_a_lorr_problem_counts_collisions() -> None:
    sc = load_lorr(MAZE)
    ref = run_lifelong(sc, LifelongOptions(horizon=100, scheduler="lorr-greedy", execution="reference"))
    pibt = run_lifelong(sc, LifelongOptions(horizon=100, scheduler="lorr-greedy"))
    assert ref.execution == "reference" and ref.collisions > 0
    assert pibt.execution == "pibt" and pibt.collisions == 0 and pibt.conflicts == 0
    again = run_lifelong(sc, LifelongOptions(horizon=100, scheduler="lorr-greedy", execution="reference"))
    assert (again.tasks_finished, again.collisions, again.conflicts) == (
        ref.tasks_finished, ref.collisions, ref.conflicts)


@pytest.mark.parametrize("name", ["mapf", "strict", "nope"])
def test_other_executions_are_refused(name: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(ValueError, match=f"execution {name} does not run task pools: use pibt or reference"):
        LifelongOptions(execution=name)  # type: ignore[arg-type]
    code, _, err = run_main(["lifelong", str(MAZE), "--execution", name], capsys)
    one_line_error(code, err, f"execution {name} does not run task pools")
