"""One scoring rule: bench and the experiment report score every strategy on the same column."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from clihelp import run_main
from goalassign.bench import run_bench, summarise
from goalassign.experiment import Store, run_experiment
from goalassign.experiment.config import Experiment
from goalassign.report import compute_table
from goalassign.scoring import PAPER, paper_key, scoring
from goalassign.spec import StrategySpec
from goalassign.vocab import Execution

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
        # Executed statically: not the paper's simulated Greedy row, so scored statically and alone.
        "Greedy static": ("static", None),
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
    summaries = {s.name: s for s in summarise([e.to_row() for e in episodes], SPECS)}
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


#: (policy, ranking, execution) -> (column, paper row): the paper's numbers stand only beside a row
#: scored the way the paper scored it (issue 21: a static Greedy stood beside the paper's 17.93).
PAPER_RULE = [
    ("optimal", None, None, "static", "optimal"),
    ("optimal", None, "static", "static", "optimal"),
    ("optimal", None, "reference", "executed", None),
    ("random", None, "static", "static", "random"),
    ("random", None, "reference", "executed", None),
    ("greedy", "every-step", None, "reference", "greedy"),
    ("greedy", "every-step", "reference", "reference", "greedy"),
    ("greedy", "every-step", "static", "static", None),
    ("greedy", "every-step", "strict", "executed", None),
    ("llm", "every-step", None, "reference", "llm-every-step-distances"),
    ("llm", "every-step", "static", "static", None),
    ("llm", "once", "reference", "reference", "llm-once-distances"),
]


@pytest.mark.parametrize(("policy", "ranking", "execution", "column", "paper_row"), PAPER_RULE)
def test_paper_numbers_only_beside_the_papers_scoring(policy: str, ranking: str | None,
                                                      execution: Execution | None, column: str,
                                                      paper_row: str | None) -> None:
    spec = StrategySpec(policy=policy, ranking=ranking, execution=execution,
                        **({"model": "gpt-4.1", "backend": "openai"} if policy == "llm" else {}))
    got = scoring(spec)
    assert (got.column, got.paper_row) == (column, paper_row)
    assert got.paper == (PAPER[paper_row][1] if paper_row else None)
    if paper_row:
        assert PAPER[paper_row][0] == column  # beside a paper number: the column the paper used


def test_bench_static_execution_labels_its_column(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """``bench --execution static``: Greedy is scored statically, says so, and has no paper number."""
    code, out, err = run_main(["bench", "--worlds", "4", "--workers", "1", "--strategies", "optimal,greedy",
                               "--execution", "static", "--out", str(tmp_path / "b")], capsys)
    assert code == 0, err
    # strategy, static, executed, gap to opt, paper, fail, ...
    cells = {c[0]: c for c in (re.split(r"\s{2,}", line.strip()) for line in out.splitlines()
                               if line.startswith(("optimal ", "greedy ")))}
    assert cells["optimal"][4] == "13.93"  # Optimal is the paper's static row under static execution
    assert cells["greedy"][4] == "-" and "17.93" not in out
    assert cells["greedy"][1].endswith("*")  # the star is on the static column it was scored on
    summary = {s["name"]: s for s in json.loads((tmp_path / "b" / "summary.json").read_text())["strategies"]}
    assert (summary["greedy"]["column"], summary["greedy"]["paper"]) == ("static", None)
    assert (summary["optimal"]["column"], summary["optimal"]["paper"]) == ("static", 13.93)
    assert summary["greedy"]["mean_makespan"] == summary["greedy"]["static"]["mean"]


def test_bench_llm_summary_counts_every_answer_status() -> None:
    """bench's LLM line names every ranking status, partial and truncated included, summed over episodes."""
    from goalassign.bench import llm_usage_lines
    from goalassign.vocab import RANK_STATUSES
    from storehelp import episode_record

    spec = StrategySpec(name="LLM", policy="llm")
    counts = [{"ok": 3, "partial": 1}, {"ok": 2, "fallback": 1, "truncated": 2}]
    rows = [episode_record(f"w{i}", "LLM", k=2, makespan=3, optimal=3,
                           stats={"calls": 4, "prompt_tokens": 40, "completion_tokens": 8,
                                  **{f"status_{st}": c.get(st, 0) for st in RANK_STATUSES}}).to_row()
            for i, c in enumerate(counts)]
    (line,) = llm_usage_lines(summarise(rows, [spec], paper_worlds=False))
    assert line.endswith("answers 5 ok / 0 repaired / 1 partial / 1 fallback / 2 truncated"), line
    assert "8 model calls" in line and "80 prompt + 16 completion tokens" in line
