"""Prompt templates: golden text of every template and variant, and the prompt's promises.

Regenerate the golden files after an intended change with
``GOALASSIGN_UPDATE_GOLDEN=1 pytest tests/test_llm_prompt.py`` and review the diff.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from goalassign.distance import Distances
from goalassign.errors import InputError
from goalassign.llm.prompt import (
    BUILTIN_TEMPLATES,
    PromptOptions,
    build_prompt,
    load_template,
    prompt_variables,
)
from goalassign.policies.base import AgentView, EpisodeState
from goalassign.world import Scenario

GOLDEN = Path(__file__).parent / "golden"
UPDATE = os.environ.get("GOALASSIGN_UPDATE_GOLDEN") == "1"


def scenario() -> Scenario:
    return Scenario.from_cells(
        6,
        agents=[[0, 0], [2, 3], [5, 5]],
        goals=[[1, 4], [0, 5], [4, 1]],
        obstacles=[[2, 2], [3, 3], [4, 4], [1, 1]],
        name="golden",
    )


def mid_state(provisional: bool = False) -> EpisodeState:
    """t=2: agent 3 has finished on goal C; agents 1 and 2 remain with goals A and B."""
    sc = scenario()
    st = EpisodeState(
        scenario=sc,
        distances=Distances(sc),
        t=2,
        positions=np.array([[0, 2], [2, 4], [4, 1]]),
        active=np.array([True, True, False]),
        remaining=[0, 1],
        targets=np.array([1, 0, 2]),
        provisional=np.array([0, 1, -1]) if provisional else None,
        moves=[["right", "right"], ["right", "stay"], ["left", "down"]],
        choices=[[1, 1], [0, 0], [2, 2]],
        trail=[[(0, 0), (0, 1), (0, 2)], [(2, 3), (2, 4), (2, 4)], [(5, 5), (5, 4), (4, 4)]],
        answers=[[(0, 1, "B is mine"), (1, 1, None)], [(0, 0, "A is closest"), (1, 0, "still A")], [(0, 2, None)] * 2],
    )
    return st


def start_state() -> EpisodeState:
    sc = scenario()
    k = sc.k
    return EpisodeState(sc, Distances(sc), 0, sc.agents.copy(), np.ones(k, bool), list(range(k)),
                        np.full(k, -1), moves=[[] for _ in range(k)], choices=[[] for _ in range(k)])


VARIANTS: dict[str, tuple[str, PromptOptions, bool]] = {
    # name: (template, options, two-round state)
    "paper-default": ("paper", PromptOptions(), False),
    "paper-no-distances": ("paper", PromptOptions(distances=False), False),
    "paper-image": ("paper", PromptOptions(image=True), False),
    "paper-others-none": ("paper", PromptOptions(others="none"), False),
    "paper-no-memory": ("paper", PromptOptions(memory=False), False),
    "paper-defects": ("paper", PromptOptions(image=True, reference_defects=True), False),
    "paper-restricted": ("paper", PromptOptions(), False),
    "informed-default": ("informed", PromptOptions(), False),
    "informed-no-distances": ("informed", PromptOptions(distances=False), False),
    "informed-image": ("informed", PromptOptions(image=True), False),
    "informed-others-none": ("informed", PromptOptions(others="none"), False),
    "informed-others-provisional": ("informed", PromptOptions(others="provisional"), True),
    "informed-no-memory": ("informed", PromptOptions(memory=False), False),
    "informed-once": ("informed", PromptOptions(ranking="once"), False),
    "compact-default": ("compact", PromptOptions(), False),
    "compact-image": ("compact", PromptOptions(image=True), False),
    "compact-minimal": ("compact", PromptOptions(distances=False, others="none", memory=False, ranking="once"), False),
}


def check_golden(name: str, text: str) -> None:
    path = GOLDEN / f"prompt-{name}.txt"
    if UPDATE or not path.exists():
        if not UPDATE:
            pytest.fail(f"missing golden file {path}; run with GOALASSIGN_UPDATE_GOLDEN=1")
        path.parent.mkdir(exist_ok=True)
        path.write_text(text, encoding="utf-8")
        return
    assert text == path.read_text(encoding="utf-8"), f"prompt {name} changed; see {path}"


@pytest.mark.parametrize("name", sorted(VARIANTS))
def test_golden_prompt(name: str) -> None:
    template, opts, two_round = VARIANTS[name]
    info = "restricted" if name.endswith("-restricted") else "full"
    view = AgentView(1, mid_state(provisional=two_round), information=info)  # type: ignore[arg-type]  # agent 2
    check_golden(name, build_prompt(view, load_template(template), opts))


@pytest.mark.parametrize("template", ["paper", "informed"])
def test_golden_prompt_at_start(template: str) -> None:
    view = AgentView(0, start_state())
    check_golden(f"{template}-start", build_prompt(view, load_template(template), PromptOptions()))


def test_paper_prompt_is_the_same_for_both_ranking_modes() -> None:
    view = AgentView(1, mid_state())
    t = load_template("paper")
    once = build_prompt(view, t, PromptOptions(ranking="once"))
    assert once == build_prompt(view, t, PromptOptions(ranking="every-step"))


def test_paper_prompt_carries_only_the_reference_information() -> None:
    text = build_prompt(AgentView(1, mid_state()), load_template("paper"), PromptOptions(image=True))
    low = text.lower()
    # what the paper's model was never told
    for phrase in ("priority", "lower-numbered", "lowest-numbered", "at every timestep", "collected once",
                   "claims it", "higher-numbered agent waits"):
        assert phrase not in low, phrase
    # what it was told, in its order
    heads = ["## Who you are", "## How the team is scored", "## Legend", "## Key reasoning rules",
             "## Team checklist", "## Conflict guidelines", "## Ranking guidelines", "## Current state",
             "## Distances", "## Question", "## Answer"]
    assert [text.index(h) for h in heads] == sorted(text.index(h) for h in heads)
    rules = text.split("## Key reasoning rules")[1].split("##")[0]
    assert rules.count("\n1.") + sum(rules.count(f"\n{i}.") for i in range(2, 7)) == 6
    assert "trust the image" in rules
    checklist = text.split("## Team checklist")[1].split("##")[0]
    assert all(f"\n{i}." in checklist for i in range(1, 7)) and "\n7." not in checklist
    assert "used later to give every agent a goal" in text
    # memory: the moves made, with their direction (a stay is no move), selections with the agent's own explanation
    assert "- Your last moves (up to five): right from (2, 3) to (2, 4)." in text
    assert "step 0: goal A (A is closest); step 1: goal A (still A)" in text
    # the reference's table: every agent, finished agent 3 as infinity; claimed goal C left out
    assert "3     |   \u221e |   \u221e" in text and "C*" not in text
    assert "```json" in text and "step-by-step" in text


def test_reference_defects_reproduce_the_reference_prompt() -> None:
    view = AgentView(1, mid_state())
    text = build_prompt(view, load_template("paper"), PromptOptions(reference_defects=True))
    assert "Obstacles: (2, 2), (3, 3), (4, 1)." in text  # not the world's (1, 1), (2, 2), (3, 3), (4, 4)
    assert '"ranking": ["B", "A", \u201cC\u201d]' in text  # straight keys, the letters' quotes mixed


@pytest.mark.parametrize("template", BUILTIN_TEMPLATES)
def test_prompt_promises(template: str) -> None:
    """Every builtin template: the world's own obstacles, straight quotes, only what is current."""
    text = build_prompt(AgentView(1, mid_state()), load_template(template), PromptOptions(image=True))
    assert "(row, col), row 0 at the bottom" in text
    # the world's own obstacles
    assert "(1, 1), (2, 2), (3, 3), (4, 4)" in text or "1: 1; 2: 2; 3: 3; 4: 4" in text
    assert not any(ch in text for ch in "\u201c\u201d\u2018\u2019"), "curly quotes"
    assert '"ranking"' in text and "A, B" in text
    assert "C at" not in text  # claimed goal C is gone
    assert "agent 3 at" not in text  # finished agent 3 is gone


def test_compact_is_shorter() -> None:
    view = AgentView(0, mid_state())
    paper = build_prompt(view, load_template("informed"), PromptOptions(image=True))
    compact = build_prompt(view, load_template("compact"), PromptOptions(image=True))
    assert len(compact) < 0.6 * len(paper)


def test_variables_follow_options() -> None:
    st = mid_state(provisional=True)
    v = prompt_variables(AgentView(0, st), PromptOptions(others="previous"))
    assert v["declared"] == [{"agent": 2, "goal": "A"}] and v["declared_kind"].startswith("targets")
    v = prompt_variables(AgentView(0, st), PromptOptions(others="provisional"))
    assert v["declared"] == [{"agent": 2, "goal": "B"}] and v["round"] == 2
    v = prompt_variables(AgentView(0, st), PromptOptions(others="none", memory=False))
    assert v["declared"] == [] and v["last_moves"] == []
    v = prompt_variables(AgentView(0, st), PromptOptions())
    assert v["last_moves"] == ["right", "right"] and v["last_choices"] == ["B", "B"]
    assert v["distance_rows"][0]["distances"] == {"A": 3, "B": 3}
    v = prompt_variables(AgentView(0, st, information="restricted"), PromptOptions())
    assert v["others"] == [] and len(v["distance_rows"]) == 1


def test_user_template(tmp_path: Path) -> None:
    p = tmp_path / "mine.j2"
    p.write_text("Agent {{ agent }} at {{ position }}; rank {{ letters_text }}.\n"
                 "{% if show_distances %}{{ distance_table }}{% endif %}\n")
    t = load_template(str(p))
    assert t.name == str(p) and len(t.sha) == 16
    text = build_prompt(AgentView(0, mid_state()), t, PromptOptions(distances=False))
    assert text == "Agent 1 at (0, 2); rank A, B.\n"


def test_template_errors(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="no such template"):
        load_template("nonexistent-template")
    bad = tmp_path / "bad.j2"
    bad.write_text("{% if %}")
    with pytest.raises(InputError, match="syntax"):
        load_template(str(bad))
    typo = tmp_path / "typo.j2"
    typo.write_text("{{ agnet }}")
    with pytest.raises(InputError, match="agnet"):
        build_prompt(AgentView(0, mid_state()), load_template(str(typo)), PromptOptions())


def test_cli_flags_reach_the_prompt(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from click.testing import CliRunner

    from goalassign.cli import cli
    from goalassign.world import save_scenario

    f = save_scenario(scenario(), tmp_path / "g.yaml")
    monkeypatch.chdir(tmp_path)  # a dry run without --records writes ./goalassign-dry-run: here, not in the repo
    res = CliRunner().invoke(cli, ["simulate", str(f), "--strategy", "llm", "--dry-run", "--reference-defects"])
    assert res.exit_code == 0, res.output
    assert "- Obstacles: (2, 2), (3, 3), (4, 1)." in res.output and "\u201cC\u201d]" in res.output
    res = CliRunner().invoke(cli, ["simulate", str(f), "--strategy", "llm", "--dry-run", "--template", "informed"])
    assert res.exit_code == 0 and "Lower numbers have priority" in res.output
    assert list((tmp_path / "goalassign-dry-run").glob("*.jsonl"))
