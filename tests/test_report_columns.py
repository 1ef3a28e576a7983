"""The report's columns are data (issue 17 item 5): one :data:`goalassign.report.COLUMNS` list builds the
Markdown and HTML tables, table.csv and the plain-text table, so a new column is one entry."""

from __future__ import annotations

import csv
import re
from pathlib import Path

import pytest

from goalassign import report
from goalassign.experiment import Store
from goalassign.report import (
    COLUMNS,
    HEADERS,
    SETTING_FIELDS,
    TABLE_FIELDS,
    Column,
    ReportRow,
    write_report,
)
from goalassign.report_settings import Setting, as_row
from goalassign.spec import StrategySpec
from storehelp import open_run
from test_report_settings import WORLDS, _episode, _scenario


@pytest.fixture()
def store(tmp_path: Path) -> Path:
    """Greedy in the paper's setting and under negotiation (messages in its stats)."""
    out = tmp_path / "store"
    with Store(out) as st:
        st.register_worlds((w, _scenario(k)) for w, k in WORLDS.items())
        run = open_run(st, [StrategySpec(name="Greedy", policy="greedy"),
                            StrategySpec(name="Greedy, negotiate", policy="greedy", protocol="negotiate", rounds=2)])
        for w, opt in zip(WORLDS, (8, 9, 7), strict=True):
            st.add_episode(_episode(w, "Greedy", opt + 1, opt, {}), run_id=run)
            st.add_episode(_episode(w, "Greedy, negotiate", opt + 1, opt, {"messages": 4, "message_tokens": 12}),
                           run_id=run)
        st.end_run(run, "finished")
    return out


def _md_tables(md: str) -> list[tuple[list[str], list[list[str]]]]:
    """report.md's tables: (headers, rows of cells)."""
    tables = []
    for block in re.findall(r"(?m)^(\| .+\|\n\|[-|]+\|\n(?:\| .*\|\n)+)", md):
        head, _, *rows = block.strip().splitlines()
        tables.append(([c.strip() for c in head.strip("|").split(" | ")],
                       [[c.strip() for c in r.strip("|").split(" | ")] for r in rows]))
    return tables


def test_the_constants_come_from_the_one_list() -> None:
    assert HEADERS[:3] == ("Strategy", "Mean makespan [95% CI]", "Gap to Optimal [95% CI]") and len(HEADERS) == 12
    assert [f for c in COLUMNS for f in c.csv] == [*TABLE_FIELDS, *SETTING_FIELDS]
    assert TABLE_FIELDS[:4] == ("strategy", "name", "column", "mean") and SETTING_FIELDS[0] == "setting"
    fields = set(ReportRow.__dataclass_fields__)
    assert {f for c in COLUMNS for f in c.csv} <= fields  # every CSV field is a row attribute


def test_a_new_column_is_one_entry(store: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """One Column added to COLUMNS shows in report.md, report.html, table.csv and the text table, in the
    sections it applies to only."""
    new = Column("Episodes run", ("episodes",), lambda r: f"{r.episodes} ep", lambda s: s.negotiate,
                 text="Episodes run")
    monkeypatch.setattr(report, "COLUMNS", (*COLUMNS, new))
    paths = write_report(store, n_boot=200)
    tables = _md_tables(paths["md"].read_text())
    assert len(tables) == 2  # the paper's setting, then negotiate
    (paper_head, _), (neg_head, neg_rows) = tables
    assert "Episodes run" not in paper_head and neg_head[-1] == "Episodes run"
    assert neg_rows[0][-1] == "3 ep"
    with paths["csv"].open() as fh:
        reader = csv.reader(fh)
        header = next(reader)
        rows = list(reader)
    assert header[-1] == "episodes" and [r[-1] for r in rows] == ["3", "3"]
    page = paths["html"].read_text()
    neg = re.search(r'<table[^>]*data-setting="rounds=2"[^>]*>(.*?)</table>', page, flags=re.S)
    assert neg is not None and "<th>Episodes run</th>" in neg.group(1) and "<td>3 ep</td>" in neg.group(1)
    assert page.count("Episodes run") == 1
    paper_text, neg_text = paths["text"].split("\n\n")
    assert "Episodes run" not in paper_text
    assert neg_text.splitlines()[1].split()[-2:] == ["Episodes", "run"]
    assert neg_text.splitlines()[3].endswith("3 ep")


def test_a_study_row_as_a_mapping() -> None:
    """A human study's rows come as mappings with the row's field names (and keys of their own)."""
    row = as_row({"strategy": "Human (planner)", "column": "static", "mean": 12.0, "ci_low": 11.0, "ci_high": 13.0,
                  "gap": 1.0, "gap_low": 0.5, "gap_high": 1.5, "optimal_pct": 25.0, "optimal_same_worlds": 11.0,
                  "failures": 0, "collisions": 0, "worlds": 4, "episodes": 8, "gaps": [1.0, 1.0],
                  "participants": 3, "decision_s": 9.5})
    assert isinstance(row, ReportRow) and row.gaps == (1.0, 1.0) and row.setting == Setting()
    assert report.table_cells(row)[:4] == ["Human (planner)", "12.00 [11.00, 13.00] (static)", "1.00 [0.50, 1.50]",
                                           "25"]
