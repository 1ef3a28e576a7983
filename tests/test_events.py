"""Events of dynamic worlds: the file form, static validation (one line naming the file), task streams and the
lifelong preset."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import goalassign as ga
from goalassign.cli import main
from goalassign.errors import InputError
from goalassign.events import Event, check_events, merge_events, poisson_stream, stream_events
from goalassign.generate import GeneratorSpec, generate_one, get_preset
from goalassign.spec import StrategySpec

BASE: dict[str, Any] = {"size": 5, "agents": [[0, 0], [4, 4]], "goals": [[0, 4], [4, 0]], "obstacles": [[2, 2]]}
ALL_KINDS = [{"t": 0, "add_goal": [1, 1]}, {"t": 2, "block": [3, 3]}, {"t": 2, "unblock": [2, 2]},
             {"t": 7, "remove_agent": 2}]


def world(events: Any, **extra: Any) -> ga.Scenario:
    return ga.Scenario.from_dict({**BASE, **extra, "events": events}, source="w.yaml")


def test_events_parse_into_typed_records_and_round_trip(tmp_path: Path) -> None:
    sc = world(ALL_KINDS)
    assert sc.events == (Event(0, "add_goal", cell=(1, 1)), Event(2, "block", cell=(3, 3)),
                         Event(2, "unblock", cell=(2, 2)), Event(7, "remove_agent", agent=1))
    assert sc.to_dict()["events"] == ALL_KINDS  # agent numbers stay 1-based in the file form
    for name in ("w.yaml", "w.json"):
        path = ga.save_scenario(sc, tmp_path / name)
        back = ga.load_scenario(path)
        assert back == sc and back.events == sc.events
    assert sc != ga.Scenario.from_dict(BASE)  # events are part of a world's identity
    assert sc.with_agents(sc.agents).events == sc.events


@pytest.mark.parametrize("value", [None, []])
def test_no_events_is_the_static_world(value: Any) -> None:
    sc = world(value)
    assert sc.events == () and sc == ga.Scenario.from_dict(BASE)
    assert "events" not in sc.to_dict()


BAD = [
    (False, "'events' must be a list"),
    ({"t": 1}, "'events' must be a list"),
    ([5], "events[0] must be a mapping"),
    ([{"t": 1}], "must name exactly one of add_goal, block, unblock, remove_agent, got none"),
    ([{"t": 1, "block": [1, 1], "unblock": [1, 1]}], "got block, unblock"),
    ([{"t": 1, "block": [1, 1], "colour": "red"}], "unknown key(s) ['colour']"),
    ([{"block": [1, 1]}], "has no 't'"),
    ([{"t": True, "block": [1, 1]}], "'t' must be an integer, got True"),
    ([{"t": 1.0, "block": [1, 1]}], "'t' must be an integer, got 1.0"),
    ([{"t": -1, "block": [1, 1]}], "t must be between 0 and 100000"),
    ([{"t": 100_001, "block": [1, 1]}], "t must be between 0 and 100000"),
    ([{"t": 5, "block": [1, 1]}, {"t": 4, "block": [1, 2]}], "comes after an event at t=5: list events in time order"),
    ([{"t": 1, "block": [1, True]}], "block must be a [row, col] pair of integers"),
    ([{"t": 1, "block": [1]}], "block must be a [row, col] pair of integers"),
    ([{"t": 1, "add_goal": [5, 0]}], "(add_goal [5, 0] at t=1): the cell is outside the 5x5 grid"),
    ([{"t": 1, "add_goal": [2, 2]}], "(add_goal [2, 2] at t=1): the cell is an obstacle then"),
    ([{"t": 1, "block": [1, 1]}, {"t": 2, "add_goal": [1, 1]}], "(add_goal [1, 1] at t=2): the cell is an obstacle"),
    ([{"t": 1, "add_goal": [0, 4]}], "the cell already holds a goal (a cell holds at most one goal)"),
    ([{"t": 1, "add_goal": [1, 1]}, {"t": 9, "add_goal": [1, 1]}], "events[1] (add_goal [1, 1] at t=9): the cell "
                                                                   "already holds a goal"),
    ([{"t": 1, "block": [2, 2]}], "(block [2, 2] at t=1): the cell is already an obstacle then"),
    ([{"t": 1, "unblock": [1, 1]}], "(unblock [1, 1] at t=1): the cell is not an obstacle then"),
    ([{"t": 1, "unblock": [2, 2]}, {"t": 1, "unblock": [2, 2]}], "events[1] (unblock [2, 2] at t=1): the cell is "
                                                                 "not an obstacle then"),
    ([{"t": 1, "remove_agent": 3}], "(remove_agent 3 at t=1): the world has agents 1..2"),
    ([{"t": 1, "remove_agent": 0}], "(remove_agent 0 at t=1): the world has agents 1..2"),
    ([{"t": 1, "remove_agent": "1"}], "remove_agent must be an agent number (1..2), got '1'"),
    ([{"t": 1, "remove_agent": 1}, {"t": 3, "remove_agent": 1}], "agent 1 is already removed by an earlier event"),
]


@pytest.mark.parametrize(("events", "message"), BAD)
def test_bad_events_are_one_line_errors_naming_the_file(events: Any, message: str) -> None:
    with pytest.raises(ga.ScenarioError) as info:
        world(events)
    text = str(info.value)
    assert text.startswith("w.yaml: ") and "\n" not in text
    assert message in text, text


def test_what_is_legal_statically() -> None:
    """Blocking an agent's start cell or a goal's cell, a goal on an agent's cell, unblocking a rectangle's cell and
    events far beyond any step limit are legal in a file: the run decides (tests/test_dynamic.py)."""
    sc = world([{"t": 0, "block": [0, 0]}, {"t": 1, "block": [0, 4]}, {"t": 2, "add_goal": [4, 4]},
                {"t": 3, "unblock": [3, 0]}, {"t": 100_000, "add_goal": [1, 3]}], obstacle_rects=[[3, 0, 3, 1]])
    assert len(sc.events) == 5
    with pytest.raises(ga.ScenarioError, match="events\\[0\\]"):
        world([{"t": 1, "add_goal": [3, 1]}], obstacle_rects=[[3, 0, 3, 1]])  # inside a rectangle: an obstacle


def test_the_events_limit() -> None:
    many = [{"t": 1, "block": [1, 1]}, {"t": 1, "unblock": [1, 1]}] * 5001
    with pytest.raises(ga.ScenarioError, match="10002 events exceeds the limit of 10000"):
        world(many)


def test_cli_rejects_a_bad_event_with_one_line_and_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text(json.dumps({**BASE, "events": [{"t": 3, "block": [2, 2]}]}))
    with pytest.raises(SystemExit) as info:
        main(["simulate", str(path), "--strategy", "greedy"])
    err = capsys.readouterr().err
    assert info.value.code == 2 and "Traceback" not in err
    assert err.strip().splitlines() == [f"error: {path}: events[0] (block [2, 2] at t=3): the cell is already an "
                                        "obstacle then"]


def test_poisson_stream_is_seeded_valid_and_poisson() -> None:
    sc = ga.generate("paper", count=1, seed=4).scenarios[0]
    a = poisson_stream(sc, 40, 0.5, 7)
    assert a == poisson_stream(sc, 40, 0.5, 7) and a != poisson_stream(sc, 40, 0.5, 8)
    assert len(a) == 40 and all(e.kind == "add_goal" for e in a)
    steps = [e.t for e in a]
    assert steps == sorted(steps) and steps[0] >= 1
    cells = {e.cell for e in a}
    assert len(cells) == 40
    taken = {tuple(c) for c in np.concatenate([sc.agents, sc.goals]).tolist()}
    assert not cells & taken and not any(sc.obstacles[c] for c in cells if c is not None)
    check_events(a, sc)  # passes the static rules
    # The rate: over many goals the mean gap is 1 / rate (a loose bound: 2000 exponential gaps, sd ~ 2.2%).
    long = poisson_stream(ga.Scenario.from_cells(60, [[0, 0]], [[0, 1]]), 2000, 2.0, 1)
    assert long[-1].t / 2000 == pytest.approx(0.5, rel=0.08)
    assert sum(e.t == long[0].t for e in long) >= 1


def test_stream_cells_are_reachable_and_avoid_the_worlds_events() -> None:
    """A walled-off pocket at the top right and every cell an event touches are never drawn."""
    sc = ga.Scenario.from_dict({"size": 4, "agents": [[0, 0]], "goals": [[0, 1]],
                                "obstacles": [[2, 3], [3, 2], [2, 2]],
                                "events": [{"t": 1, "block": [1, 1]}, {"t": 2, "add_goal": [0, 2]}]})
    free = 16 - 3 - 1 - 1 - 1 - 2  # obstacles, the pocket (3, 3), the agent, the goal, two event cells
    stream = poisson_stream(sc, free, 1.0, 0)
    assert {e.cell for e in stream} == {(0, 3), (1, 0), (1, 2), (1, 3), (2, 0), (2, 1), (3, 0), (3, 1)}
    with pytest.raises(InputError, match="has 8 free reachable cells .* too few for a stream of 9 goals"):
        poisson_stream(sc, 9, 1.0, 0)
    merged = stream_events(sc, free, 1.0, 0)
    assert len(merged) == free + 2 and [e.t for e in merged] == sorted(e.t for e in merged)
    check_events(merged, sc)
    assert stream_events(sc, None, None, 0) == sc.events


def test_merge_is_stable_world_events_first() -> None:
    a = (Event(2, "block", cell=(1, 1)), Event(5, "unblock", cell=(1, 1)))
    b = (Event(2, "add_goal", cell=(3, 3)), Event(1, "add_goal", cell=(0, 3)))
    assert merge_events(a, sorted(b, key=lambda e: e.t)) == (b[1], a[0], b[0], a[1])


@pytest.mark.parametrize(("goals", "rate"), [(0, 1.0), (True, 1.0), (10_001, 1.0), (5, 0.0), (5, -1.0), (5, True),
                                             (5, 101.0)])
def test_bad_stream_parameters(goals: Any, rate: Any) -> None:
    with pytest.raises(InputError):
        poisson_stream(ga.Scenario.from_dict(BASE), goals, rate, 0)


def test_lifelong_preset_is_the_paper_world_plus_a_deterministic_stream() -> None:
    paper, lifelong = get_preset("paper"), get_preset("lifelong")
    assert lifelong.stream_goals == 20 and lifelong.stream_rate == 0.5
    for i in (0, 1, 17):
        p, _ = generate_one(paper, 3, i)
        w, _ = generate_one(lifelong, 3, i)
        again, _ = generate_one(lifelong, 3, i)
        assert w == again and w.events == again.events
        assert {k: v for k, v in w.to_dict().items() if k != "events"} == p.to_dict()
        assert len(w.events) == 20 and all(e.kind == "add_goal" for e in w.events)
        check_events(w.events, w)
    # Pinned: the same events on any machine (numpy's PCG64 stream, platform-independent).
    w0, _ = generate_one(lifelong, 0, 0)
    assert [e.to_dict() for e in w0.events[:4]] == [{"t": 1, "add_goal": [5, 17]}, {"t": 8, "add_goal": [10, 4]},
                                                    {"t": 8, "add_goal": [1, 16]}, {"t": 10, "add_goal": [4, 8]}]
    assert w0.events[-1].to_dict() == {"t": 50, "add_goal": [14, 13]}


def test_generator_stream_options_are_validated() -> None:
    with pytest.raises(ValueError, match="stream_rate applies only with stream_goals"):
        GeneratorSpec(stream_rate=1.0)
    with pytest.raises(ValueError, match="do not fit"):
        GeneratorSpec(size=4, agents=(2, 2), obstacles=(2, 2), stream_goals=11)
    with pytest.raises(ValueError):
        GeneratorSpec(stream_goals=True)
    w, _ = generate_one(GeneratorSpec(stream_goals=3, stream_rate=2.0), 0, 0)
    assert len(w.events) == 3


def test_strategy_stream_options() -> None:
    base = StrategySpec(policy="optimal")
    stream = StrategySpec(policy="optimal", stream_goals=20)
    assert "stream_goals" not in base.options() and "stream_rate" not in base.options()
    assert stream.options()["stream_rate"] == 0.5 and stream.resolved_execution() == "reference"
    assert stream.fingerprint() == StrategySpec(policy="optimal", stream_goals=20, stream_rate=0.5).fingerprint()
    assert stream.fingerprint() != StrategySpec(policy="optimal", stream_goals=20, stream_rate=1).fingerprint()
    assert stream.fingerprint() != base.fingerprint()
    cases: list[tuple[dict[str, Any], str]] = [({"stream_rate": 1.0}, "stream_rate applies only with stream_goals"),
                         ({"stream_goals": 5, "execution": "static"}, "execution 'reference' only"),
                         ({"stream_goals": 5, "view_radius": 3, "policy": "optimal"}, "view_radius applies to "
                                                                                        "policies greedy and llm"),
                         ({"stream_goals": 0}, "greater than or equal to 1"),
                         ({"stream_goals": True}, "valid integer"),
                         ({"stream_goals": 5, "stream_rate": True}, "valid number"),
                         ({"stream_goals": 5, "stream_rate": 0}, "greater than 0")]
    for bad, message in cases:
        with pytest.raises(ValueError, match=message):
            StrategySpec(**{"policy": "greedy", **bad})
    assert StrategySpec(policy="greedy", stream_goals=5, view_radius=3).options()["view_radius"] == 3


def test_experiment_files_take_the_stream_options(tmp_path: Path) -> None:
    from goalassign.experiment.config import load_experiment

    path = tmp_path / "exp.yaml"
    path.write_text("title: s\nworlds: {preset: lifelong, count: 2}\nstrategies:\n"
                    "  - {name: G, policy: greedy, stream_goals: 5, stream_rate: 2.0}\n")
    exp = load_experiment(path)
    assert exp.strategies[0].spec.stream_goals == 5 and exp.worlds.generator().stream_goals == 20
    path.write_text("title: s\nworlds: {preset: paper, count: 2}\nstrategies:\n"
                    "  - {name: G, policy: greedy, stream_rate: 2.0}\n")
    with pytest.raises(InputError, match="stream_rate applies only with stream_goals"):
        load_experiment(path)
