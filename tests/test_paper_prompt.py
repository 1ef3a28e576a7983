"""Template ``paper`` against the reference prompt: every listed fact appears, no sentence is copied.

``docs/semantics.md`` walks the reference code's ranking prompt line by line; the
first code span of each row's third column is text that the rendered ``paper``
prompt must contain. ``tests/data/reference-prompt-8gram-sha256.txt`` holds the
first 16 hex digits of the SHA-256 of every 8-word run of the reference prompt's
text (lower-cased, words ``[a-z0-9]+``), and no builtin template may share one.
"""

from __future__ import annotations

import hashlib
import re
from functools import lru_cache
from importlib import resources
from pathlib import Path

import pytest

from goalassign.llm.prompt import BUILTIN_TEMPLATES, PromptOptions, build_prompt, load_template
from goalassign.policies.base import AgentView
from test_llm_prompt import mid_state, start_state

ROOT = Path(__file__).resolve().parent.parent
HASHES = Path(__file__).parent / "data" / "reference-prompt-8gram-sha256.txt"
_SPAN = re.compile(r"(`+)\s?(.+?)\s?\1")
_JINJA = re.compile(r"\{%.*?%\}|\{\{.*?\}\}|\{#.*?#\}", re.S)


def table_rows() -> list[list[str]]:
    """The rows of the prompt table in docs/semantics.md (cells, stripped)."""
    text = (ROOT / "docs" / "semantics.md").read_text("utf-8")
    section = text.split("### The prompt: template `paper`")[1].split("\n### ")[0]
    rows = [ln for ln in section.splitlines() if ln.startswith("| ") and not ln.startswith("| #")]
    return [[c.strip() for c in ln.strip().strip("|").split(" | ")] for ln in rows]


def listed_phrases() -> list[tuple[str, str]]:
    out = []
    for cells in table_rows():
        m = _SPAN.search(cells[2])
        if m is not None:
            out.append((cells[0], m.group(2)))
    return out


@lru_cache(maxsize=1)
def rendered() -> str:
    return build_prompt(AgentView(1, mid_state()), load_template("paper"),
                        PromptOptions(image=True, distances=True, memory=True))


def test_the_table_is_complete_and_numbered() -> None:
    rows = table_rows()
    assert [r[0] for r in rows] == [str(i) for i in range(1, len(rows) + 1)]
    assert len(rows) >= 70 and all(len(r) == 4 and r[1] for r in rows)
    assert len(listed_phrases()) == len(rows) - 1  # only the mixed-quote row has no text in the default prompt


@pytest.mark.parametrize(("row", "phrase"), listed_phrases())
def test_every_listed_fact_is_in_the_rendered_prompt(row: str, phrase: str) -> None:
    assert phrase in rendered(), f"row {row}: {phrase!r}"


def test_the_prompt_adds_nothing_the_reference_did_not_say() -> None:
    text = rendered()
    for added in ("r*6", "(cell ", "timestep 2", "already taken", "adds one to the row", "not drawn", "(you)",
                  "C*", "2 other agents", "3 goals", "Rank each free goal once"):
        assert added not in text, added
    start = build_prompt(AgentView(0, start_state()), load_template("paper"), PromptOptions(image=True))
    assert "none, this is the first step" in start and "committed to: none." in start


def _grams(text: str) -> list[str]:
    words = re.findall(r"[a-z0-9]+", _JINJA.sub(" ", text).lower())
    return [" ".join(words[i:i + 8]) for i in range(len(words) - 7)]


def _shared(text: str, hashes: set[str]) -> list[str]:
    return [g for g in _grams(text) if hashlib.sha256(g.encode()).hexdigest()[:16] in hashes]


@pytest.mark.parametrize("template", BUILTIN_TEMPLATES)
def test_no_template_shares_an_8_word_run_with_the_reference(template: str) -> None:
    hashes = set(HASHES.read_text("utf-8").split())
    assert len(hashes) > 1000
    source = resources.files("goalassign.llm").joinpath("templates", f"{template}.j2").read_text("utf-8")
    assert _shared(source, hashes) == []
    for opts in (PromptOptions(image=True), PromptOptions(image=True, reference_defects=True),
                 PromptOptions(distances=False)):
        assert _shared(build_prompt(AgentView(1, mid_state()), load_template(template), opts), hashes) == []


def test_the_overlap_check_can_fail() -> None:
    """A run of 8 words is found across Jinja tags, case and punctuation; 7 shared words are not a run."""
    phrase = "goal must end up with exactly one agent"
    hashes = {hashlib.sha256(phrase.encode()).hexdigest()[:16]}
    assert _shared("1. Every goal must end {{ x }} up, with EXACTLY one agent: no two", hashes) == [phrase]
    assert _shared("goal must end up with exactly one", hashes) == []
