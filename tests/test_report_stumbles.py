"""The report's newcomer stumbles (issue 21 item 7), each on a real render: the gap figures keep their
text and width whatever the labels, the bar chart's legend lists only what is drawn, stand-in rows are
pipeline checks with empty gap cells, and the page's tables fit a 1,400 px window (Debian's chromium
and chromedriver, skipped cleanly without them)."""

from __future__ import annotations

import csv
import math
import re
from pathlib import Path
from typing import Any

import pytest

from goalassign.experiment import Store
from goalassign.report import PIPELINE_MARK, PIPELINE_NOTE, write_report
from goalassign.report_figures import draw_gap_by_agents, draw_gap_distribution, fig_gap_by_agents
from goalassign.report_settings import ReportRow
from goalassign.spec import StrategySpec
from storehelp import open_run
from test_report_settings import WORLDS, _episode, _scenario, driver, dynamic_store  # noqa: F401  (the fixtures: Chromium, a sectioned store)

STAND_IN = "SmolLM2-135M-Instruct (llama-cpp, q8_0)"
GPT = "GPT-4.1 every step, distances"


def _row(name: str, by_k: dict[int, float] | None = None, *, gaps: tuple[float, ...] = (1.0, 2.0, 3.0),
         fallback: bool = False, policy: str = "greedy", column: str = "reference") -> ReportRow:
    """A report row with the numbers the gap figures read."""
    by_k = {2: 1.0, 3: 2.0} if by_k is None else by_k
    mean = sum(gaps) / len(gaps) if gaps else math.nan
    return ReportRow(strategy=name, name=name, column=column, mean=10.0, ci_low=9.0, ci_high=11.0, gap=mean,
                     gap_low=mean, gap_high=mean, optimal_pct=0.0, optimal_same_worlds=9.0, failures=0,
                     collisions=0, worlds=len(gaps), episodes=len(gaps), gaps=gaps, gap_by_agents=by_k,
                     fallback=fallback, policy=policy)


def _inside(fig: Any, artists: list[Any]) -> list[str]:
    """The texts of ``artists`` that stick out of the figure (after its layout is drawn)."""
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    box = fig.bbox
    out = []
    for a in artists:
        bb = a.get_window_extent(renderer)
        if not (box.x0 - 1 <= bb.x0 and bb.x1 <= box.x1 + 1 and box.y0 - 1 <= bb.y0 and bb.y1 <= box.y1 + 1):
            out.append(a.get_text() if hasattr(a, "get_text") else repr(a))
    return out


# --------------------------------------------------------------------- the box plot

LONG = "SmolLM2-135M-Instruct, stand-in for GPT-4.1 every step, distances, informed prompt (2 worlds)"
LABELS = {
    "short": ["Greedy", "Random"],
    "long names": [LONG, "GPT-4.1 once, distances, at temperature 1e-7 with the paper's prompt", "Greedy"],
    "many rows": [f"Strategy {i} with a fairly long descriptive name" for i in range(12)],
    "one long word": ["X" * 70, "Greedy"],
}


@pytest.mark.parametrize("labels", LABELS.values(), ids=LABELS.keys())
def test_gap_distribution_keeps_its_title_labels_and_width(labels: list[str]) -> None:
    fig = draw_gap_distribution([_row(name) for name in labels])
    ax = fig.axes[0]
    ticks = ax.get_yticklabels()
    assert _inside(fig, [ax.title, ax.xaxis.label, *ticks]) == []  # nothing clipped
    assert ax.get_position().width >= 0.5  # the plot keeps at least half the width beside its labels
    assert all(len(line) <= 36 for t in ticks for line in t.get_text().split("\n") if " " in line)


# --------------------------------------------------------------------- the bar chart's legend

BARS = {  # case -> (rows, the legend's entries)
    "a pipeline check has no bar and no entry": (
        [_row("Greedy"), _row(f"{STAND_IN}, stand-in for {GPT}", {2: 0.0}, fallback=True, policy="llm")],
        ["Greedy"]),
    "a row without an optimal makespan": ([_row("Greedy"), _row("Auction", {}, gaps=())], ["Greedy"]),
    "a row at 0 everywhere says so": ([_row("Greedy"), _row("Min-sum", {2: 0.0, 3: 0.0})],
                                      ["Greedy", "Min-sum (0 at every k)"]),
    "the static Optimal row is the reference": (
        [_row("Optimal", {2: 0.0, 3: 0.0}, policy="optimal", column="static"), _row("Greedy")], ["Greedy"]),
    "a long name wraps": ([_row(LONG), _row("Random")], [LONG, "Random"]),
}


@pytest.mark.parametrize(("rows", "entries"), BARS.values(), ids=BARS.keys())
def test_bar_legend_lists_only_what_is_drawn(rows: list[ReportRow], entries: list[str]) -> None:
    fig = draw_gap_by_agents(rows)
    (legend,) = fig.legends
    texts = legend.get_texts()
    assert [t.get_text().replace("\n", " ") for t in texts] == entries
    ax = fig.axes[0]
    assert len(ax.patches) == 2 * len(entries)  # one bar per entry and number of agents (2 and 3)
    assert _inside(fig, [ax.title, ax.xaxis.label, *texts]) == []


# --------------------------------------------------------------------- stand-in rows

@pytest.fixture()
def standin_store(tmp_path: Path) -> Path:
    """Optimal, Greedy and Random on 3 worlds, and a GPT-4.1 row run on a stand-in model on 2 of them,
    where it is optimal (as the embedded model is on the paper run's two 2-agent worlds)."""
    out = tmp_path / "standin"
    with Store(out) as store:
        store.register_worlds((w, _scenario(k)) for w, k in WORLDS.items())
        run = open_run(store, [StrategySpec(name="Optimal", policy="optimal"),
                               StrategySpec(name="Greedy", policy="greedy"), StrategySpec(name="Random", policy="random")])
        gpt = StrategySpec(name=GPT, policy="llm", backend="openai", model="gpt-4.1", ranking="every-step")
        small = gpt.model_copy(update={"backend": "llama-cpp", "model": None, "template": "compact"})
        store.register_strategy(name=GPT, fingerprint=small.fingerprint(), policy="llm", options=small.options(),
                                configured=gpt.model_dump(exclude_none=True), model_used=STAND_IN, fallback=True,
                                note="", position=3, world_limit=2, skipped=False)
        for (w, k), opt in zip(WORLDS.items(), (10, 12, 8), strict=True):
            for name, extra in (("Optimal", 0), ("Greedy", 2), ("Random", 4)):
                store.add_episode(_episode(w, name, opt + extra, opt, {}), run_id=run)
            if k == 2:
                store.add_episode(_episode(w, GPT, opt, opt, {}), run_id=run)
        store.end_run(run, "finished")
    return out


def _cells_by_name(headers: list[str], rows: list[list[str]]) -> dict[str, dict[str, str]]:
    return {r[0]: dict(zip(headers, r, strict=True)) for r in rows}


def _md_table(md: str) -> dict[str, dict[str, str]]:
    lines = [line for line in md.splitlines() if line.startswith("| ")]
    split = [[c.strip() for c in line.strip()[1:-1].split(" | ")] for line in lines]
    return _cells_by_name(split[0], split[1:])


def _html_table(page: str) -> dict[str, dict[str, str]]:
    table = page.split('<table id="table1"', 1)[1].split("</table>", 1)[0]
    heads = re.findall(r"<th[^>]*>(.*?)</th>", table)
    rows = [re.findall(r"<td[^>]*>(.*?)</td>", tr) for tr in re.findall(r"<tr data-strategy=[^>]*>(.*?)</tr>", table)]
    return _cells_by_name(heads, rows)


def _text_table(text: str) -> dict[str, dict[str, str]]:
    head, rule, *body = text.splitlines()
    spans = [(m.start(), m.end()) for m in re.finditer(r"-+", rule)]

    def cut(line: str) -> list[str]:
        return [line[a:b].strip() for a, b in spans]
    return _cells_by_name(cut(head), [cut(line) for line in body if line.strip() and line != PIPELINE_NOTE])


def test_stand_in_rows_are_pipeline_checks(standin_store: Path) -> None:
    paths = write_report(standin_store, n_boot=200)
    label = f"{STAND_IN.split(' (')[0]}, stand-in for {GPT} (2 worlds)"
    md, page, text = paths["md"].read_text(), paths["html"].read_text(), paths["text"]
    for name, table in (("report.md", _md_table(md)), ("report.html", _html_table(page)),
                        ("text", _text_table(text))):
        check = table[label + PIPELINE_MARK]
        gap = "Gap to Optimal" if name == "text" else "Gap to Optimal [95% CI]"
        assert check[gap] == "", name  # no "0.00" beside the paper's 15.12
        assert check.get("Optimal %", "") == "", name
        assert check["Paper"] == "15.12" and check["Model used"] == STAND_IN, name
        assert table["Greedy"][gap] == "2.00" and table["Greedy"].get("Optimal %", "0") == "0", name
    assert f"- {PIPELINE_NOTE}" in md and f"<li>{PIPELINE_NOTE}</li>" in page.replace("&#x27;", "'")
    assert text.endswith(PIPELINE_NOTE)
    assert f"- {label}: ran on 2 of 3 worlds\n" in md  # not "the gap column is paired and comparable"
    # table.csv keeps the data: the stand-in's own numbers, under a name that says it is a stand-in.
    with paths["csv"].open() as fh:
        rows = {r["strategy"]: r for r in csv.DictReader(fh)}
    assert rows[label]["gap"] == "0.0" and rows[label]["optimal_pct"] == "100.0" and rows[label]["model"] == STAND_IN
    # The gap figures leave it out: the same bytes as without it.
    with Store(standin_store, create=False) as store:
        from goalassign.report import compute_table

        table_rows = compute_table(store, n_boot=200)
    assert fig_gap_by_agents(table_rows) == fig_gap_by_agents([r for r in table_rows if not r.fallback])


# --------------------------------------------------------------------- the page at 1,400 px

@pytest.mark.parametrize("which", ["standin_store", "dynamic_store"])
def test_tables_fit_a_1400px_window(which: str, request: pytest.FixtureRequest, driver: Any,  # noqa: F811
                                    tmp_path: Path) -> None:
    """No page-wide horizontal overflow; the paper's table fits, a wider one scrolls inside its own box."""
    from selenium.webdriver.common.by import By

    out = request.getfixturevalue(which)
    paths = write_report(out, n_boot=200)
    driver.set_window_size(1400, 1000)
    try:
        driver.get(paths["html"].resolve().as_uri())
        width = driver.execute_script("return document.documentElement.clientWidth")
        assert width >= 1300  # the window is about 1,400 px wide (less any scroll bar)
        assert driver.execute_script("return document.documentElement.scrollWidth") <= width
        body_right = driver.execute_script("return document.body.getBoundingClientRect().right")
        for table in driver.find_elements(By.TAG_NAME, "table"):
            box = table.find_element(By.XPATH, "..")
            assert box.get_attribute("class") == "scroll"
            assert driver.execute_script("return arguments[0].getBoundingClientRect().right", box) <= body_right + 1
            fits = driver.execute_script("return arguments[0].scrollWidth <= arguments[0].clientWidth", box)
            setting = table.get_attribute("data-setting")
            if setting in (None, "paper"):
                assert fits, setting  # the paper's twelve columns fit
        driver.save_screenshot(str(tmp_path / f"{which}.png"))  # kept for a look by hand
    finally:
        driver.set_window_size(1280, 800)
