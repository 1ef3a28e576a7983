"""The LLM pipeline checked against oracles whose answers have a known exact result.

An oracle server (tests/oracles.py) reads the distance table out of each prompt
and answers as Greedy (or as the optimal assignment) would. Through the real
openai SDK, the real templates, the real parser and the real simulation, an LLM
row driven by it must then equal the classical row on every world: makespan,
failure, collisions, arrivals and the goal each agent finished on. That proves
the prompt's numbers are right and that the pipeline adds nothing.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest

import goalassign as ga
from goalassign.runtime import Runtime
from oracles import OracleServer, oracle_ranking, read_table

pytestmark = pytest.mark.slow

N_WORLDS = 200


@pytest.fixture(scope="module")
def worlds() -> list[tuple[ga.Scenario, ga.Distances]]:
    return [(w, ga.Distances(w)) for w in ga.generate("paper", count=N_WORLDS, seed=2026).scenarios]


@pytest.fixture(scope="module")
def greedy_server() -> Iterator[OracleServer]:
    s = OracleServer("greedy")
    yield s
    s.close()


@pytest.fixture(scope="module")
def optimal_server() -> Iterator[OracleServer]:
    s = OracleServer("optimal")
    yield s
    s.close()


def outcome(res: ga.EpisodeResult) -> tuple[Any, ...]:
    return res.makespan, res.failed, res.collisions, res.arrivals, res.finished_on, res.initial_targets


def compare(server: OracleServer, worlds: list[tuple[ga.Scenario, ga.Distances]], reference: ga.StrategySpec,
            **llm: Any) -> int:
    """Run the LLM row and ``reference`` on every world; returns the number of LLM calls made."""
    spec = ga.StrategySpec(policy="llm", base_url=server.url, model="oracle", concurrency=4, max_retries=0,
                           **llm)
    calls = 0
    for w, d in worlds:
        got = ga.run_strategy(w, spec, distances=d, runtime=Runtime(use_cache=False))
        want = ga.run_strategy(w, reference, distances=d)
        assert outcome(got) == outcome(want), f"{w.name}: {outcome(got)} != {outcome(want)} ({llm})"
        assert got.stats["status_ok"] == got.stats["calls"] > 0 and got.stats["errors"] == 0
        calls += got.stats["calls"]
    return calls


GREEDY_EVERY = ga.StrategySpec(policy="greedy", ranking="every-step")
GREEDY_ONCE = ga.StrategySpec(policy="greedy", ranking="once")
OPTIMAL_SIMULATED = ga.StrategySpec(policy="optimal", execution="reference")


def test_greedy_oracle_every_step_equals_greedy(greedy_server: OracleServer, worlds: Any) -> None:
    """The paper's row as run by default: template paper, free text, fenced JSON."""
    calls = compare(greedy_server, worlds, GREEDY_EVERY, ranking="every-step")
    assert calls > 5 * N_WORLDS


@pytest.mark.parametrize(("template", "structured"), [("informed", "json_schema"), ("paper", "json_object"),
                                                      ("informed", "none"), ("compact", "json_object")])
def test_greedy_oracle_every_step_other_forms(greedy_server: OracleServer, worlds: Any, template: str,
                                              structured: str) -> None:
    compare(greedy_server, worlds[:40], GREEDY_EVERY, ranking="every-step", template=template,
            structured=structured)


@pytest.mark.parametrize(("template", "structured", "n"), [("paper", "none", N_WORLDS), ("informed", "json_schema", N_WORLDS),
                                                           ("paper", "json_object", 50), ("informed", "none", 50)])
def test_greedy_oracle_once_equals_greedy_once(greedy_server: OracleServer, worlds: Any, template: str,
                                               structured: str, n: int) -> None:
    compare(greedy_server, worlds[:n], GREEDY_ONCE, ranking="once", template=template, structured=structured)


@pytest.mark.parametrize(("template", "structured"), [("paper", "none"), ("informed", "json_schema")])
def test_optimal_oracle_equals_optimal_simulated(optimal_server: OracleServer, worlds: Any, template: str,
                                                 structured: str) -> None:
    compare(optimal_server, worlds, OPTIMAL_SIMULATED, ranking="once", execution="reference",
            template=template, structured=structured)


def test_the_image_adds_nothing(greedy_server: OracleServer, worlds: Any) -> None:
    compare(greedy_server, worlds[:3], GREEDY_EVERY, ranking="every-step", image=True)
    content = greedy_server.last["messages"][0]["content"]
    assert isinstance(content, list) and content[1]["type"] == "image_url"


def test_the_oracle_reads_the_prompt_not_the_world() -> None:
    """The oracle's only input is the text: a doctored table changes its answer."""
    text = "agent   | A | B | C*\n--------+---+---+---\n1       | 4 | 2 | 1\n2 (you) | 1 | 3 | 9\n"
    assert read_table(text)[:3] == (2, ["A", "B"], [1, 3])
    assert oracle_ranking("greedy", text) == ["A", "B"]
    assert oracle_ranking("greedy", text.replace("2 (you) | 1 | 3", "2 (you) | 5 | 3")) == ["B", "A"]
    # bottleneck: 1->B (2), 2->A (1) beats 1->A (4), 2->B (3)
    assert oracle_ranking("optimal", text) == ["A", "B"]
    assert oracle_ranking("optimal", text.replace("1       | 4 | 2", "1       | 1 | 2")) == ["A", "B"]
