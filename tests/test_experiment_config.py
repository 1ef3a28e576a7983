"""Experiment files: the minimal shape, fallbacks, limits and one-line errors for bad files."""

from __future__ import annotations

from pathlib import Path

import pytest

from goalassign.experiment import load_experiment, resolve_plan
from goalassign.experiment.config import EMBEDDED_MODEL

ROOT = Path(__file__).resolve().parents[1]

MINIMAL = """
worlds: {preset: paper, count: 100, seed: 0}        # or {dir: path/to/scenarios}
strategies:
  - {name: optimal, policy: optimal, execution: static}
  - {name: greedy, policy: greedy, ranking: every-step}
  - {name: gpt41-every-step, policy: llm, backend: openai, model: gpt-4.1, ranking: every-step, distances: true, image: true}
  - {name: local-server, policy: llm, backend: openai, base_url: "http://127.0.0.1:8080/v1", model: smollm2, ranking: once, image: false}
trials: 1
out: runs/example
"""


def write(tmp: Path, text: str, name: str = "e.yaml") -> Path:
    p = tmp / name
    p.write_text(text)
    return p


def test_minimal_shape(tmp_path: Path) -> None:
    exp = load_experiment(write(tmp_path, MINIMAL))
    assert [e.name for e in exp.strategies] == ["optimal", "greedy", "gpt41-every-step", "local-server"]
    assert exp.worlds.preset == "paper" and exp.worlds.count == 100 and exp.trials == 1
    assert exp.out == Path("runs/example")
    # No key: GPT-4.1 falls back to the embedded model; the local server needs no key.
    plan = {p.name: p for p in resolve_plan(exp, env={}).strategies}
    gpt = plan["gpt41-every-step"]
    assert gpt.fallback and gpt.spec.backend == "llama-cpp" and gpt.spec.model is None
    assert gpt.model_used == EMBEDDED_MODEL and "OPENAI_API_KEY not set" in gpt.note
    assert gpt.spec.ranking == "every-step" and gpt.spec.distances is True and gpt.spec.image is False
    local = plan["local-server"]
    assert not local.fallback and local.spec.base_url == "http://127.0.0.1:8080/v1"
    assert "smollm2" in local.model_used
    # With a key: GPT-4.1 as written.
    gpt = {p.name: p for p in resolve_plan(exp, env={"OPENAI_API_KEY": "sk-x"}).strategies}["gpt41-every-step"]
    assert not gpt.fallback and gpt.spec.model == "gpt-4.1" and gpt.spec.backend == "openai"
    assert gpt.spec.fingerprint() != plan["gpt41-every-step"].spec.fingerprint()


def test_paper_experiment_rows() -> None:
    exp = load_experiment(ROOT / "experiments" / "paper.yaml")
    assert exp.worlds.count == 100 and exp.worlds.preset == "paper"
    plan = {p.name: p for p in resolve_plan(exp, env={}).strategies}
    from goalassign.bench import PAPER, paper_key

    keys = {paper_key(p.configured) for p in plan.values()}
    assert set(PAPER) <= keys  # every row of the paper's table is there
    llava = plan["LLaVA every step"]
    assert llava.skipped and "LLAVA_BASE_URL" in llava.note
    limited = [p for p in plan.values() if p.worlds is not None or p.subset is not None]
    assert limited and all(p.spec.policy == "llm" and p.fallback for p in limited)
    # With the endpoints configured, nothing falls back, and --full lifts every limit.
    env = {"OPENAI_API_KEY": "sk-x", "LLAVA_BASE_URL": "http://127.0.0.1:11434/v1"}
    plan = {p.name: p for p in resolve_plan(exp, env=env, full=True).strategies}
    assert plan["LLaVA every step"].spec.base_url == "http://127.0.0.1:11434/v1"
    assert not any(p.fallback or p.skipped for p in plan.values())
    assert all(p.worlds is None and p.subset is None for p in plan.values())


@pytest.mark.parametrize(("text", "expected"), [
    ("worlds: {preset: paper}\nstrategies: [{name: g, policy: greedy, rankng: once}]\n", "strategies[0].rankng: unknown field"),
    ("worlds: {preset: paper}\nstrategies: [{name: g, policy: gredy}]\n", "strategies[0].policy: should be"),
    ("worlds: {preset: nope}\nstrategies: [{name: g, policy: greedy}]\n", "worlds.preset: unknown preset 'nope'"),
    ("worlds: {preset: paper, dir: x}\nstrategies: [{name: g, policy: greedy}]\n", "worlds: give exactly one of"),
    ("worlds: {preset: paper}\nstrategies: [{policy: greedy}]\n", "strategies[0]: every strategy needs a 'name'"),
    ("worlds: {preset: paper}\nstrategies: [{name: g, policy: greedy}, {name: g, policy: random}]\n", "used twice"),
    ("worlds: {preset: paper}\nstrategies: [{name: g, policy: greedy, model: x}]\n", "apply only to policy 'llm'"),
    ("worlds: {preset: paper}\nstrategies: [{name: g, policy: greedy}]\ntrials: 0\n", "trials: "),
    ("worlds: {preset: paper, overrides: {agents: [5, 2]}}\nstrategies: [{name: g, policy: greedy}]\n", "overrides"),
    ("worlds: {preset: paper}\nstrategies: [{name: g, policy: greedy}\n", "invalid YAML at line"),
    ("- just a list\n", "must be a mapping"),
])
def test_bad_files_one_line_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str, expected: str) -> None:
    from goalassign.cli import main

    out = tmp_path / "out"
    p = write(tmp_path, text)
    with pytest.raises(SystemExit) as ex:
        main(["run", str(p), "--out", str(out)])
    assert ex.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith(f"error: {p}: ") and expected in err[0], err[0]
    assert not out.exists()  # nothing half-written


def test_dir_worlds_and_subset(tmp_path: Path) -> None:
    from goalassign.experiment import build_worlds
    from goalassign.generate import generate
    from goalassign.world import save_scenario

    scen = tmp_path / "scen"
    scen.mkdir()
    for sc in generate("paper", 4, seed=2).scenarios:
        save_scenario(sc, scen / f"{sc.name}.yaml")
    exp = load_experiment(write(tmp_path, "worlds: {dir: scen, subset: [w00001, w00003]}\n"
                                          "strategies: [{name: g, policy: greedy}]\n"))
    assert [w.wid for w in build_worlds(exp)] == ["w00001", "w00003"]
    exp = load_experiment(write(tmp_path, "worlds: {preset: paper, count: 10, first: 3}\n"
                                          "strategies: [{name: g, policy: greedy}]\n"))
    assert [w.wid for w in build_worlds(exp)] == ["w00000", "w00001", "w00002"]
