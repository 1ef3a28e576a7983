"""Template files (``--template FILE``, issue 21, item 4): rendered in Jinja's sandbox within limits.

Every fault of a template file (a loop or a range too large, a macro that calls itself, a tag that reads
another file, a division by zero, an undefined variable, a string made too large) is one ``error:`` line
naming the file, exit 2, before any episode runs (the file is rendered once on a sample world when it
is loaded), and nothing is written. The builtin templates render as before (their golden text:
test_llm_prompt.py). The limits are made small here so that each case takes a moment.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from clihelp import run_main, tree_digest
from goalassign.errors import InputError
from goalassign.llm import prompt
from goalassign.llm.prompt import PromptOptions, build_prompt, load_template, sample_view
from goalassign.world import Scenario, save_scenario

#: name -> (template text, what the error line says)
CASES: dict[str, tuple[str, str]] = {
    "huge-range": ("{% for i in range(100000) %}{% for j in range(100000) %}{% endfor %}{% endfor %}",
                   "SecurityError: more than 20,000 loop steps"),
    "range-too-big": ("{% for i in range(10**9) %}x{% endfor %}", "the number 1000000000 as a width or a count"),
    "range-over-jinja-max": ("{% for i in range(-60000, 60000) %}x{% endfor %}", "OverflowError: Range too big"),
    "loop-over-a-huge-string": ("{% for c in 'x' * 10**9 %}{% endfor %}", "a repetition of 1 x 1000000000"),
    "recursive-macro": ("{% macro m(n) %}{{ m(n + 1) }}{% endmacro %}{{ m(0) }}",
                        "calls nested more than 100 deep"),
    "fan-out-macro": ("{% macro m(n) %}{% if n %}{{ m(n-1) }}{{ m(n-1) }}{% endif %}{% endmacro %}{{ m(40) }}",
                      "more than 2,000 calls"),
    "include": ("Agent {{ agent }}\n{% include 'other.j2' %}", "line 2: {% include %} is not allowed"),
    "import": ("{% import 'macros.j2' as m %}{{ m.x() }}", "{% import %} is not allowed"),
    "from-import": ("{% from 'macros.j2' import x %}", "{% from ... import %} is not allowed"),
    "extends": ("{% extends 'base.j2' %}", "{% extends %} is not allowed"),
    "division-by-zero": ("Agent {{ agent }}\n{{ 1 / 0 }}", "at line 2: ZeroDivisionError: division by zero"),
    "modulo-by-zero": ("{{ agent % 0 }}", "ZeroDivisionError"),
    "undefined-variable": ("{{ agnet }}", "UndefinedError: 'agnet' is undefined"),
    "undefined-attribute": ("{{ goals[0].colour }}", "UndefinedError"),
    "type-error": ("{{ agent + 'x' }}", "TypeError"),
    "unsafe-attribute": ("{{ ''.__class__.__mro__ }}", "SecurityError: access to attribute '__class__'"),
    "huge-repeat": ("{{ 'x' * 10000000000 }}", "a repetition of 1 x 10000000000 items"),
    "huge-power": ("{{ 10 ** 100000000 }}", "an exponent above 1000"),
    "doubling": ("{% set ns = namespace(s='x') %}{% for i in range(40) %}{% set ns.s = ns.s ~ ns.s %}"
                 "{% endfor %}", "over the 100,000 limit"),
    "doubling-lists": ("{% set ns = namespace(s=[1]) %}{% for i in range(40) %}{% set ns.s = ns.s + ns.s %}"
                       "{% endfor %}", "a concatenation over the 100,000 limit"),
    "endless-output": ("{% for i in range(10000) %}{{ 'y' * 99 }}{% endfor %}", "characters of output"),
    "huge-width-filter": ("{{ 'x'|center(1000000000) }}", "the number 1000000000 as a width"),
    "growing-filter": ("{% set ns = namespace(s='x') %}{% for i in range(12) %}"
                       "{% set ns.s = ns.s|replace('x', 'xxxxxxxxxx') %}{% endfor %}", "over the 100,000 limit"),
    "huge-width-method": ("{{ 'x'.ljust(1000000000) }}", "the number 1000000000 as a width"),
    "huge-width-format": ("{{ '{:>1000000000}'.format(1) }}", "the number 1000000000 as a width"),
    "huge-width-percent": ("{{ '%1000000000d' % 1 }}", "the number 1000000000 as a width"),
    "syntax-error": ("{% if %}", "template syntax error at line 1"),
}


@pytest.fixture()
def small_limits(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(prompt, "MAX_LOOP_STEPS", 20_000)
    monkeypatch.setattr(prompt, "MAX_CALLS", 2_000)
    monkeypatch.setattr(prompt, "MAX_RENDER_CHARS", 100_000)


@pytest.fixture()
def folder(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.chdir(tmp_path)
    sc = Scenario.from_cells(5, agents=[[0, 0], [4, 4]], goals=[[2, 1], [3, 3]], obstacles=[[2, 2]], name="w")
    save_scenario(sc, tmp_path / "w.yaml")
    return tmp_path




def simulate(template: str, capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    """``simulate`` with the template at an address nothing listens on: an episode that ran would end in
    'cannot reach the endpoint', not in the template's error."""
    return run_main(["simulate", "w.yaml", "--strategy", "llm", "--template", template, "--base-url",
                     "http://127.0.0.1:9/v1", "--model", "m", "--no-cache"], capsys)


@pytest.mark.usefixtures("small_limits")
@pytest.mark.parametrize("case", CASES, ids=list(CASES))
def test_a_faulty_template_file_is_one_line(case: str, folder: Path, capsys: pytest.CaptureFixture[str]) -> None:
    text, problem = CASES[case]
    f = folder / f"{case}.j2"
    f.write_text(text, encoding="utf-8")
    before = tree_digest(folder)
    code, out, err = simulate(f.name, capsys)
    assert "Traceback" not in err, err
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and out == "", (code, err)
    assert lines[0].startswith(f"error: {f.name}: ") and problem in lines[0], lines[0]
    assert tree_digest(folder) == before


def test_a_template_that_fails_on_some_world_only(folder: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """It loads (the sample world has 3 agents); on a 2-agent world its first prompt is the same one line."""
    f = folder / "two.j2"
    f.write_text("Agent {{ agent }} of {{ n_agents }}: {{ 6 // (n_agents - 2) }} {{ letters_text }}\n")
    assert load_template(str(f)).name == str(f)
    code, out, err = simulate(f.name, capsys)
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and out == "" and "Traceback" not in err, err
    assert lines[0].startswith("error: two.j2: cannot render the template at line 1: ZeroDivisionError"), lines[0]


def test_empty_or_missing_template_names(folder: Path) -> None:
    """An empty name is refused (never the default template); the default is no name at all."""
    for name in ("", "   "):
        with pytest.raises(InputError, match="the template is empty"):
            load_template(name)
    assert load_template(None).name == "paper"
    with pytest.raises(InputError, match="no such template"):
        load_template("missing.j2")


def test_limits_leave_a_large_honest_template_alone(tmp_path: Path) -> None:
    """A file with loops, macros and filters within the limits renders exactly what Jinja renders."""
    f = tmp_path / "fine.j2"
    f.write_text("{% macro cell(g) %}{{ g.letter }}@{{ g.pos }}{% endmacro %}"
                 "Agent {{ agent }}: {% for g in goals %}{{ cell(g) }}{{ '; ' if not loop.last }}{% endfor %}.\n"
                 "{% for row in distance_rows %}{{ '%-3s'|format(row.agent) }}"
                 "{% for lab, d in row.distances|dictsort %} {{ lab }}={{ d }}{% endfor %};\n{% endfor %}"
                 "{{ '{:>4}'.format(n_goals) }} {{ ('ab' * 3) ~ ('-' * 2) }} {{ 2 ** 10 }}\n")
    text = build_prompt(sample_view(), load_template(str(f)), PromptOptions())
    assert text == ("Agent 1: A@(1, 4); B@(0, 5); C@(4, 1).\n1   A=4 B=4 C=4;\n2   A=1 B=3 C=5;\n3   A=4 B=6 C=4;\n"
                    "   3 ababab-- 1024\n")
