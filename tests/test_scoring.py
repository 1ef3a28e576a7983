"""One scoring rule: bench and the experiment report score every strategy on the same column."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from goalassign.bench import run_bench, summarise
from goalassign.experiment import Store, run_experiment
from goalassign.experiment.config import Experiment
from goalassign.report import compute_table
from goalassign.scoring import PAPER, paper_key, scoring
from goalassign.spec import StrategySpec

SPECS = [
    StrategySpec(name="Optimal", policy="optimal"),
    StrategySpec(name="Optimal walked", policy="optimal", execution="reference"),
    StrategySpec(name="Optimal strict", policy="optimal", execution="strict"),
    StrategySpec(name="Greedy", policy="greedy"),
    StrategySpec(name="Greedy static", policy="greedy", execution="static"),
    StrategySpec(name="Random", policy="random"),
    StrategySpec(name="Min-sum walked", policy="min-sum", execution="reference"),
    StrategySpec(name="Auction", policy="auction"),
    StrategySpec(name="Bottleneck strict", policy="bottleneck", execution="strict"),
]


def test_the_rule() -> None:
    got = {s.display_name: (scoring(s).column, scoring(s).paper_row) for s in SPECS}
    assert got == {
        "Optimal": ("static", "optimal"),
        # Walked by a simulation: scored on what it was asked to do, not beside the paper's static row.
        "Optimal walked": ("executed", None),
        "Optimal strict": ("executed", None),
        "Greedy": ("reference", "greedy"),
        "Greedy static": ("reference", "greedy"),
        "Random": ("static", "random"),
        "Min-sum walked": ("executed", None),
        "Auction": ("static", None),
        "Bottleneck strict": ("executed", None),
    }
    assert scoring(SPECS[0]).paper == PAPER["optimal"][1] == 13.93
    # A stand-in model is scored beside the row its file configured.
    gpt = StrategySpec(policy="llm", model="gpt-4.1", backend="openai")
    small = StrategySpec(policy="llm", model="SmolLM2", backend="llama-cpp", distances=False)
    assert scoring(small, gpt).paper_row == paper_key(gpt) == "llm-every-step-distances"


@pytest.fixture(scope="module")
def store_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("scoring") / "out"
    exp = Experiment.model_validate({
        "worlds": {"preset": "paper", "count": 8, "seed": 3},
        "strategies": [s.model_dump(exclude_none=True) for s in SPECS],
        "out": str(out), "record_steps": "none",
    })
    run_experiment(exp, workers=1, executor="inline", progress=False, log=lambda _m: None)
    return out


def test_bench_and_report_score_every_strategy_the_same_way(store_dir: Path) -> None:
    with Store(store_dir, create=False) as store:
        table = {r.name: r for r in compute_table(store, n_boot=200)}
        episodes = store.episodes()
    assert set(table) == {s.display_name for s in SPECS}
    summaries = {s.name: s for s in summarise(episodes, SPECS)}
    for spec in SPECS:
        name = spec.display_name
        rep, ben = table[name], summaries[name]
        assert (rep.column, rep.paper_row) == (ben.column, paper_key(spec) if rep.paper_row else None), name
        assert rep.paper == ben.paper, name
        # One trial per world: the report's mean over worlds is the bench's mean over episodes.
        assert rep.episodes == ben.episodes == 8
        assert rep.mean == pytest.approx(ben.mean_makespan), name
        assert rep.gap == pytest.approx(ben.gap["mean"]), name
    # The case the two used to disagree on: Optimal under the reference simulation.
    assert table["Optimal walked"].column == summaries["Optimal walked"].column == "executed"
    assert table["Optimal walked"].paper is None and summaries["Optimal walked"].paper is None
    assert table["Optimal"].column == "static" and table["Optimal"].gap == 0


def test_bench_run_scores_like_its_rows() -> None:
    """bench's own run: the static column is the t=0 assignment's, whatever execution walked it."""
    specs = [StrategySpec(name="Optimal", policy="optimal"),
             StrategySpec(name="Optimal walked", policy="optimal", execution="reference")]
    rows = run_bench(specs, worlds=6, seed=2, workers=1)
    s = {x.name: x for x in summarise(rows, specs)}
    walked = [r["makespan"] for r in rows if r["strategy"] == "Optimal walked"]
    assert s["Optimal"].column == "static" and s["Optimal"].gap["mean"] == 0 and s["Optimal"].paper == 13.93
    assert s["Optimal walked"].column == "executed" and s["Optimal walked"].paper is None
    assert s["Optimal walked"].mean_makespan == pytest.approx(float(np.mean(walked)))
