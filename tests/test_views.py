"""Partial observability (``view_radius``, ``goals_known``; goalassign.views).

* A view radius of N or more is full information exactly, world by world (greedy
  every step and once, reference and strict; LLM rows through the oracle server,
  whose prompts must be byte-identical too).
* Hand-worked small worlds: an agent walks its belief map (a wall it has not
  seen yet is walked into view first) and explores toward unseen cells until it
  sees a goal.
* The prompt shows only what the agent sees; options validate with one-line errors.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

import goalassign as ga
from clihelp import run_main
from goalassign.runtime import Runtime
from oracles import OracleServer


@pytest.fixture(scope="module")
def worlds() -> list[tuple[ga.Scenario, ga.Distances]]:
    return [(w, ga.Distances(w)) for w in ga.generate("paper", count=100, seed=31).scenarios]


def outcome(res: ga.EpisodeResult) -> tuple[Any, ...]:
    return (res.makespan, res.failed, res.collisions, res.arrivals, res.finished_on, res.initial_targets,
            res.paths)


@pytest.mark.parametrize(("ranking", "execution"), [("every-step", "reference"), ("once", "reference"),
                                                    ("every-step", "strict")])
def test_radius_n_is_full_information_for_greedy(worlds: Any, ranking: str, execution: str) -> None:
    for w, d in worlds:
        full = ga.StrategySpec(policy="greedy", ranking=ranking, execution=execution)  # type: ignore[arg-type]
        for radius in (w.size - 1, w.size, 3 * w.size):
            view = ga.StrategySpec(policy="greedy", ranking=ranking, execution=execution,  # type: ignore[arg-type]
                                   view_radius=radius)
            assert outcome(ga.run_strategy(w, view, distances=d)) == outcome(ga.run_strategy(w, full, distances=d)), \
                (w.name, radius)


def test_a_small_radius_changes_results(worlds: Any) -> None:
    """Not a no-op: with radius 2 and goals seen only nearby, some world runs differently."""
    differ = sum(outcome(ga.run_strategy(w, ga.StrategySpec(policy="greedy", view_radius=2), distances=d))
                 != outcome(ga.run_strategy(w, "greedy", distances=d)) for w, d in worlds[:20])
    assert differ > 0


@pytest.fixture(scope="module")
def oracle() -> Iterator[OracleServer]:
    s = OracleServer("greedy")
    yield s
    s.close()


def test_radius_n_is_full_information_for_llm_prompts_included(worlds: Any, oracle: OracleServer,
                                                               monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("NO_PROXY", "127.0.0.1,localhost")
    for template in ("paper", "compact"):
        for w, d in worlds[:15]:
            base = dict(policy="llm", base_url=oracle.url, model="oracle", max_retries=0, template=template)
            full = ga.run_strategy(w, ga.StrategySpec(**base), distances=d, runtime=Runtime(use_cache=False))
            view = ga.run_strategy(w, ga.StrategySpec(**base, view_radius=w.size), distances=d,
                                   runtime=Runtime(use_cache=False))
            assert outcome(view) == outcome(full) == outcome(ga.run_strategy(w, "greedy", distances=d))
            assert [c.messages for c in view.calls] == [c.messages for c in full.calls]


CORRIDOR = {"size": 5, "agents": [[0, 2]], "goals": [[0, 4]],
            "obstacles": [[r, c] for r in range(1, 5) for c in range(5)]}


def test_an_agent_that_sees_no_goal_explores_until_it_does() -> None:
    """A one-row corridor, radius 1: at (0, 2) the agent sees cols 1-3 and no goal. It explores toward the
    nearest unseen cell (cols 0 and 4 tie; left comes before right), sees col 0 is empty, turns, and at
    (0, 3) sees the goal at col 4. With goals known it walks straight there."""
    sc = ga.Scenario.from_dict(CORRIDOR)
    seen = ga.run_strategy(sc, ga.StrategySpec(policy="greedy", view_radius=1))
    assert seen.paths[0] == [(0, 2), (0, 1), (0, 2), (0, 3), (0, 4)] and seen.makespan == 4 and not seen.failed
    known = ga.run_strategy(sc, ga.StrategySpec(policy="greedy", view_radius=1, goals_known=True))
    assert known.paths[0] == [(0, 2), (0, 3), (0, 4)] and known.makespan == 2
    assert outcome(ga.run_strategy(sc, ga.StrategySpec(policy="greedy", view_radius=4))) == \
        outcome(ga.run_strategy(sc, "greedy"))


def test_an_agent_walks_its_belief_map_around_a_wall_it_discovers() -> None:
    """5x5, a wall at col 2 over rows 0-2, agent (0, 0), goal (0, 4), radius 1, goals known.

    Believing the grid open it steps right (3 to go); at (0, 1) it sees the wall, and its belief
    field sends it up col 1 and over row 3 (the full-information agent goes up col 0 first)."""
    sc = ga.Scenario.from_dict({"size": 5, "agents": [[0, 0]], "goals": [[0, 4]],
                                "obstacles": [[0, 2], [1, 2], [2, 2]]})
    res = ga.run_strategy(sc, ga.StrategySpec(policy="greedy", view_radius=1, goals_known=True))
    assert res.paths[0] == [(0, 0), (0, 1), (1, 1), (2, 1), (3, 1), (3, 2), (3, 3), (2, 3), (1, 3), (0, 3), (0, 4)]
    full = ga.run_strategy(sc, "greedy")
    assert full.paths[0][:2] == [(0, 0), (1, 0)] and full.makespan == res.makespan == 10


def test_the_prompt_shows_only_what_the_agent_sees() -> None:
    sc = ga.Scenario.from_dict({"size": 12, "agents": [[0, 0], [11, 11]], "goals": [[1, 1], [10, 10]],
                                "obstacles": [[2, 1], [9, 9]]})
    spec = ga.StrategySpec(policy="llm", template="compact", ranking="once", view_radius=2)
    res = ga.run_strategy(sc, spec, runtime=Runtime(dry_run=True))
    first, second = (c.messages[0]["content"] for c in res.calls)
    assert "Obstacles (row: cols): 2: 1." in first and "9: 9" not in first
    assert "Goals: A at (1, 1)." in first and "(10, 10)" not in first
    assert "Agents: 1 at (0, 0)." in first and "(11, 11)" not in first
    assert "Obstacles (row: cols): 9: 9." in second and "Goals: B at (10, 10)." in second
    full = ga.run_strategy(sc, spec.model_copy(update={"view_radius": None}), runtime=Runtime(dry_run=True))
    assert "Goals: A at (1, 1); B at (10, 10)." in full.calls[0].messages[0]["content"]


@pytest.mark.parametrize(("args", "message"), [
    (["--strategy", "optimal", "--view-radius", "3"], "view_radius applies to policies greedy and llm"),
    (["--strategy", "greedy", "--goals-known"], "goals_known applies only with view_radius"),
    (["--strategy", "greedy", "--view-radius", "0"], "0"),
])
def test_options_validate_with_one_line_errors(world_file: Path, capsys: pytest.CaptureFixture[str],
                                               args: list[str], message: str) -> None:
    code, _, err = run_main(["simulate", str(world_file), *args], capsys)
    lines = err.strip().splitlines()
    assert code == 2 and "Traceback" not in err and message in lines[-1]
    assert len([ln for ln in lines if ln.startswith("error") or ln.startswith("Error")]) == 1


def test_cli_runs_a_view_radius(world_file: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import json

    code, out, _ = run_main(["simulate", str(world_file), "--strategy", "greedy", "--view-radius", "5", "--json"],
                            capsys)
    assert code == 0
    assert json.loads(out)["makespan"] == ga.run_strategy(ga.load_scenario(world_file), "greedy").makespan


def test_defaults_keep_todays_fingerprints() -> None:
    plain = ga.StrategySpec(policy="greedy")
    assert "view_radius" not in plain.options() and "goals_known" not in plain.options()
    assert ga.StrategySpec(policy="greedy", view_radius=3).fingerprint() == \
        ga.StrategySpec(policy="greedy", view_radius=3, goals_known=False).fingerprint() != plain.fingerprint()
