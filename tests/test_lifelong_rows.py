"""Lifelong task pools as strategy rows (issue 20, items 1, 2 and 7): the ``horizon`` option, one
execution path to an EpisodeRecord with its TaskPoolStats part, simulate / bench / run on LoRR problem
files, the store, and the report's "Lifelong task pools" table and throughput figure.

Real components throughout: the real CLI (in this process), real store files, the real report. Step
times are wall-clock and never asserted; every other number is compared with what the episode recorded.
"""

from __future__ import annotations

import csv
import json
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest
from pydantic import ValidationError

from clihelp import one_line_error, run_main
from goalassign import vocab
from goalassign.execution import run_strategy
from goalassign.experiment import Store
from goalassign.experiment.config import parse_experiment
from goalassign.generate import generate_one, get_preset
from goalassign.lifelong import REASSIGNS, SCHEDULERS, LifelongOptions
from goalassign.lorr import load_lorr
from goalassign.records import EpisodeRecord, EpisodeStats, TaskPoolStats
from goalassign.report import LIFELONG_COLUMNS, write_report
from goalassign.spec import StrategySpec

DATA = Path(__file__).parent / "data" / "lorr"
MAZE = DATA / "maze.domain" / "maze-example_40.json"
ROOM = DATA / "room.domain" / "room-example_150.json"
#: Wall-clock fields: measured, kept, never compared.
TIMES = ("step_ms_mean", "step_ms_max")


def _untimed(p: TaskPoolStats | None) -> dict[str, Any]:
    assert p is not None
    return {k: v for k, v in p.to_dict().items() if k.removeprefix("pool_") not in TIMES}


# ----------------------------------------------------------------------------- the option


def test_vocabulary_matches_the_lifelong_module() -> None:
    """The policies that schedule task pools are lifelong's schedulers, and the defaults are its defaults
    (one place each: vocab, which lifelong and its CLI read)."""
    assert set(vocab.LIFELONG_POLICIES) == set(SCHEDULERS)
    assert vocab.REASSIGNS == REASSIGNS
    d = LifelongOptions()
    assert (d.reassign, d.switch_penalty, d.execution) == (vocab.DEFAULT_REASSIGN, vocab.DEFAULT_SWITCH_PENALTY,
                                                           vocab.DEFAULT_LIFELONG_EXECUTION)
    for name in ("horizon", "reassign", "switch_penalty"):
        assert name in vocab.STRATEGY_OPTIONS and name in StrategySpec.model_fields


def test_unset_options_stay_out_of_the_identity() -> None:
    """A strategy without horizon has none of the task-pool keys in its options (its fingerprint is the one
    it always had); with horizon the resolved reassign is, the penalty only where it acts."""
    for policy in ("greedy", "optimal", "auction"):
        assert not {"horizon", "reassign", "switch_penalty"} & set(StrategySpec(policy=policy).options())
    a = StrategySpec(policy="optimal", horizon=100)
    assert a.options()["reassign"] == "never" and "switch_penalty" not in a.options()
    assert a.resolved_execution() == "pibt" and a.resolved_ranking() == "every-step"
    assert a.fingerprint() == StrategySpec(policy="optimal", horizon=100, reassign="never").fingerprint()
    assert a.fingerprint() != StrategySpec(policy="optimal", horizon=200).fingerprint()
    b = StrategySpec(policy="optimal", horizon=100, reassign="until-pickup")
    assert b.options()["switch_penalty"] == vocab.DEFAULT_SWITCH_PENALTY
    assert b.fingerprint() != StrategySpec(policy="optimal", horizon=100, reassign="until-pickup",
                                           switch_penalty=5).fingerprint()
    # A stored horizon strategy's options read back as the same strategy (the report and the store do).
    again = StrategySpec.model_validate({**b.options(), "name": "x"})
    assert again.fingerprint() == b.fingerprint()


@pytest.mark.parametrize(("data", "needle"), [
    ({"policy": "random", "horizon": 10}, "policy 'random' does not schedule task pools"),
    ({"policy": "llm", "horizon": 10}, "policy 'llm' does not schedule task pools"),
    ({"policy": "greedy", "horizon": 10, "execution": "mapf"}, "execution 'mapf' does not run task pools"),
    ({"policy": "greedy", "horizon": 10, "execution": "static"}, "execution 'static' does not run task pools"),
    ({"policy": "greedy", "reassign": "until-pickup"}, "apply only with horizon"),
    ({"policy": "greedy", "horizon": 10, "switch_penalty": 3}, "switch_penalty applies only with reassign"),
    ({"policy": "greedy", "horizon": 10, "view_radius": 2}, "view_radius do not apply with horizon"),
    ({"policy": "greedy", "horizon": 10, "ranking": "once"}, "ranking do not apply with horizon"),
    ({"policy": "greedy", "horizon": 0}, "greater than or equal to 1"),
])
def test_spec_refusals(data: dict[str, Any], needle: str) -> None:
    with pytest.raises(ValidationError, match=needle):
        StrategySpec.model_validate(data)


def test_lorr_greedy_outside_a_pool_is_greedy() -> None:
    """On one-shot worlds lorr-greedy's rule is the paper's greedy: the same episode, under its own name."""
    for i in range(8):
        sc, _ = generate_one(get_preset("paper"), 3, i)
        a, b = run_strategy(sc, "lorr-greedy", seed=i), run_strategy(sc, "greedy", seed=i)
        assert a.strategy == "lorr-greedy" and b.strategy == "greedy"
        assert (a.makespan, a.failed, a.arrivals, a.finished_on, a.collisions, a.initial_targets) == (
            b.makespan, b.failed, b.arrivals, b.finished_on, b.collisions, b.initial_targets)


# ----------------------------------------------------------------------------- the record


def test_run_strategy_gives_the_episode_record() -> None:
    sc = load_lorr(MAZE)
    for policy, execution in (("lorr-greedy", "pibt"), ("auction", "pibt"), ("greedy", "reference")):
        rec = run_strategy(sc, StrategySpec(policy=policy, horizon=40, execution=execution), seed=4, trial=1)
        assert isinstance(rec, EpisodeRecord)
        p = rec.stats.pool
        assert p is not None and p.horizon == rec.makespan == 40 and p.size == 60
        assert (rec.agents, rec.execution, rec.ranking, rec.failed) == (40, execution, "every-step", False)
        assert rec.arrivals == [None] * 40 and rec.finished_on == [None] * 40 and rec.initial_targets == [-1] * 40
        assert rec.static_makespan is None and rec.optimal_makespan is None and (rec.trial, rec.seed) == (1, 4)
        assert p.tasks_finished > 0 and p.throughput == p.tasks_finished / 40
        if execution == "pibt":
            assert p.conflicts == 0 and rec.collisions == 0
        assert (p.messages > 0) == (policy == "auction")
        # The flat form reads back into the same part; the same seed gives the same episode.
        assert EpisodeStats.from_flat(rec.stats.to_dict()).pool == p
        again = run_strategy(sc, StrategySpec(policy=policy, horizon=40, execution=execution), seed=4, trial=1)
        assert _untimed(again.stats.pool) == _untimed(p)
    until = run_strategy(sc, StrategySpec(policy="optimal", horizon=40, reassign="until-pickup"), seed=4)
    assert until.ranking == "until-pickup" and until.stats.pool is not None
    # A record without the part (a dynamic world's stats) reads back without it.
    dyn = {"events": 1, "goals_total": 3, "goals_served": 2, "service_mean": 1.5, "service_max": 2,
           "throughput_100": 4.0}
    assert EpisodeStats.from_flat(dyn).pool is None and EpisodeStats.from_flat(dyn).dynamic is not None


def test_store_round_trips_the_part(tmp_path: Path) -> None:
    from storehelp import open_run

    sc = load_lorr(MAZE, 20)
    spec = StrategySpec(name="lg", policy="lorr-greedy", horizon=30)
    rec = replace(run_strategy(sc, spec, seed=2), wall_s=0.5)
    with Store(tmp_path) as store:
        store.register_worlds([(sc.name, sc.to_dict())])
        run_id = open_run(store, [spec])
        assert store.add_episode(rec, run_id=run_id)
        (back,) = store.episodes()
        assert back.stats.pool == rec.stats.pool  # exactly: the step times too
        assert back.stats.to_dict() == rec.stats.to_dict()
        assert (back.makespan, back.agents, back.arrivals, back.initial_targets) == (
            rec.makespan, rec.agents, rec.arrivals, rec.initial_targets)
        stored = store.world(sc.name)
        assert stored is not None and stored["meta"]["lifelong"]["task_pool"] == 30


# ----------------------------------------------------------------------------- simulate and bench


def test_simulate_problem_file_with_horizon(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, err = run_main(["simulate", str(MAZE), "--strategy", "lorr-greedy", "--horizon", "50", "--seed",
                               "3", "--json"], capsys)
    assert code == 0, err
    (line,) = out.splitlines()
    rec = json.loads(line)
    expected = run_strategy(load_lorr(MAZE), StrategySpec(policy="lorr-greedy", horizon=50), seed=3)
    keys = set(TaskPoolStats.keys())
    assert keys <= set(rec)
    assert {k: rec[k] for k in keys if k.removeprefix("pool_") not in TIMES} == _untimed(expected.stats.pool)
    assert (rec["makespan"], rec["execution"], rec["strategy"]) == (50, "pibt", "lorr-greedy")
    assert "not modelled: agentCounter" in err  # the LoRR rules not modelled, one line on stderr
    code, out, err = run_main(["simulate", str(MAZE), "--strategy", "optimal", "--horizon", "20"], capsys)
    assert code == 0 and "tasks " in out and "throughput" in out and "conflicts 0" in out, out + err


def test_cli_refusals(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, _, err = run_main(["simulate", str(MAZE), "--strategy", "random", "--horizon", "10"], capsys)
    one_line_error(code, err, "policy 'random'", "task pools")
    code, _, err = run_main(["simulate", str(MAZE), "--strategy", "greedy", "--horizon", "10", "--execution",
                             "mapf"], capsys)
    one_line_error(code, err, "execution 'mapf'")
    code, _, err = run_main(["generate", "--count", "1", "--out", str(tmp_path / "w")], capsys)
    assert code == 0, err
    world = next((tmp_path / "w").iterdir())
    code, _, err = run_main(["simulate", str(world), "--strategy", "greedy", "--horizon", "10"], capsys)
    one_line_error(code, err, world.name, "no task list")
    code, _, err = run_main(["bench", "--dir", str(tmp_path / "w"), "--strategies", "greedy", "--horizon", "10"],
                            capsys)
    one_line_error(code, err, "no task list")
    code, _, err = run_main(["simulate", str(MAZE), "--strategy", "greedy", "--reassign", "until-pickup"], capsys)
    one_line_error(code, err, "reassign", "horizon")
    exp = tmp_path / "bad.yaml"
    exp.write_text(f"worlds: {{dir: {tmp_path / 'w'}}}\nstrategies: [{{name: lg, policy: lorr-greedy, horizon: 5}}]\n"
                   f"out: {tmp_path / 'bad'}\n")
    code, _, err = run_main(["run", str(exp)], capsys)
    one_line_error(code, err, "strategy 'lg'", world.stem, "no task list")
    assert not (tmp_path / "bad").exists()  # refused before anything is written


def test_bench_on_a_folder_of_problems(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "b"
    code, text, err = run_main(["bench", "--dir", str(MAZE.parent), "--strategies", "greedy,lorr-greedy",
                                "--horizon", "30", "--workers", "1", "--out", str(out)], capsys)
    assert code == 0, err
    with (out / "episodes.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert [r["strategy"] for r in rows] == ["greedy", "lorr-greedy"]
    summary = json.loads((out / "summary.json").read_text())["task_pools"]
    for row, s in zip(rows, summary, strict=True):
        assert int(row["pool_tasks_finished"]) == s["pool_tasks_finished"]
        assert f"tasks {s['pool_tasks_finished']}," in text


# ----------------------------------------------------------------------------- run, store, report


def test_run_store_and_report(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    exp = tmp_path / "tiny.yaml"
    exp.write_text(f"""
title: tiny task pools
worlds:
  problems:
    - {{file: {MAZE}, teams: [20, 40]}}
    - {{file: {ROOM}}}
strategies:
  - {{name: lorr-greedy, policy: lorr-greedy, horizon: 60}}
  - {{name: optimal, policy: optimal, horizon: 60}}
  - {{name: one-shot greedy, policy: greedy}}
out: {tmp_path / "out"}
""")
    code, _, err = run_main(["run", str(exp), "--workers", "1"], capsys)
    assert code == 0, err
    out = tmp_path / "out"
    with Store(out, create=False, readonly=True) as store:
        episodes = store.episodes()
        assert {w["world"] for w in store.worlds()} == {"maze-example_40-t20", "maze-example_40-t40",
                                                       "room-example_150"}
    pooled = [ep for ep in episodes if ep.strategy != "one-shot greedy"]
    assert len(pooled) == 6 and all(ep.stats.pool is not None for ep in pooled)
    assert all(ep.stats.pool is None for ep in episodes if ep.strategy == "one-shot greedy")
    assert {ep.agents for ep in pooled if ep.world.startswith("maze")} == {20, 40}
    # The store's part is what run_strategy gives for that world, strategy and seed (step times aside).
    ep = next(e for e in pooled if e.world == "maze-example_40-t20" and e.strategy == "optimal")
    sc = load_lorr(MAZE, 20)
    direct = run_strategy(replace(sc, name=ep.world), StrategySpec(name="optimal", policy="optimal", horizon=60),
                          seed=ep.seed or 0)
    assert _untimed(direct.stats.pool) == _untimed(ep.stats.pool)

    paths = write_report(out, n_boot=200)
    md = Path(paths["md"]).read_text()
    head, _, pools = md.partition("## Lifelong task pools")
    assert pools, md
    assert "one-shot greedy" in head and "Mean makespan" in head
    for name in ("lorr-greedy", "optimal"):
        assert f"| {name} |" not in head  # task-pool rows stay out of the makespan table
    headers = [c.header for c in LIFELONG_COLUMNS]
    table = [ln for ln in pools.splitlines() if ln.startswith("| ") and not ln.startswith("| Strategy")]
    cells = {(r[0], r[1]): dict(zip(headers, r, strict=True))
             for r in ([c.strip() for c in ln.strip("|").split("|")] for ln in table)}
    assert len(cells) == 6
    for e in pooled:
        p = e.stats.pool
        assert p is not None
        row = cells[(e.strategy, e.world)]
        assert row["Robots"] == f"{e.agents:,}" and row["Pool"] == f"{p.size:,}"
        assert row["Tasks finished"] == f"{p.tasks_finished:,.1f}"
        assert row["Throughput (tasks / step)"] == f"{p.throughput:.3f}"
        assert row["Conflicts"] == "0" and row["Horizon"] == "60"
        assert row["Service max"] == str(p.service_max)
    with (out / "table.csv").open() as fh:
        assert [r["name"] for r in csv.DictReader(fh)] == ["one-shot greedy"]
    with (out / "lifelong.csv").open() as fh:
        lrows = list(csv.DictReader(fh))
    for e in pooled:
        r = next(x for x in lrows if (x["strategy"], x["world"]) == (e.strategy, e.world))
        assert float(r["tasks_finished"]) == e.stats.pool.tasks_finished  # type: ignore[union-attr]
        assert r["problem"] == ("maze-example_40" if e.world.startswith("maze") else "room-example_150")
    fig = out / "fig-lifelong-throughput.png"
    assert fig in paths["figures"] and fig.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "Lifelong task pools" in Path(paths["html"]).read_text()
    assert "not modelled" in pools  # each problem's line of the LoRR rules not modelled
    capsys.readouterr()
    code, printed, err = run_main(["report", str(out), "--boot", "200"], capsys)
    assert code == 0, err
    assert str(out / "lifelong.csv") in printed.splitlines() and str(fig) in printed.splitlines()


@pytest.mark.parametrize(("worlds", "needle"), [
    ({"problems": [{"file": str(MAZE), "teams": [20, 20]}]}, "given twice"),
    ({"problems": [{"file": str(MAZE), "teams": [0]}]}, "greater than or equal to 1"),
    ({"problems": [{"file": str(MAZE)}], "dir": "."}, "exactly one of"),
    ({"problems": []}, "at least 1"),
])
def test_worlds_problems_refusals(worlds: dict[str, Any], needle: str) -> None:
    from goalassign.errors import InputError

    with pytest.raises(InputError, match=needle):
        parse_experiment({"worlds": worlds, "strategies": [{"name": "g", "policy": "greedy", "horizon": 5}]})


def test_teams_of_a_scenario_file_are_refused(tmp_path: Path) -> None:
    from goalassign.errors import InputError
    from goalassign.experiment.runner import world_refs
    from goalassign.world import save_scenario

    sc, _ = generate_one(get_preset("paper"), 0, 0)
    path = save_scenario(sc, tmp_path / "w.yaml")
    exp = parse_experiment({"worlds": {"problems": [{"file": str(path), "teams": [2]}]},
                            "strategies": [{"name": "g", "policy": "greedy", "horizon": 5}]})
    with pytest.raises(InputError, match="'teams' applies to a LoRR problem"):
        world_refs(exp.worlds)
    exp = parse_experiment({"worlds": {"problems": [{"file": str(path)}]},
                            "strategies": [{"name": "g", "policy": "greedy", "horizon": 5}]})
    with pytest.raises(InputError, match="no task list"):
        world_refs(exp.worlds)


def test_a_folder_of_problem_files_is_worlds() -> None:
    """``worlds.dir`` reads a LoRR problem .json as its world with the task list (the store keeps it)."""
    from goalassign.experiment.runner import world_refs

    exp = parse_experiment({"worlds": {"dir": str(MAZE.parent)},
                            "strategies": [{"name": "g", "policy": "greedy", "horizon": 5}]})
    (ref,) = world_refs(exp.worlds)
    assert ref.wid == MAZE.stem and ref.agents == 40
    assert ref.data["meta"]["lifelong"] == load_lorr(MAZE).meta["lifelong"]
