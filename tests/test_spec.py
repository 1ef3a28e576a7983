"""Strategy fingerprints and where the paper's numbers are shown."""

from __future__ import annotations

import json
from pathlib import Path

from click.testing import CliRunner

from goalassign.cli import cli
from goalassign.spec import StrategySpec


def test_fingerprint_ignores_name_but_not_options() -> None:
    a = StrategySpec(name="a", policy="greedy")
    b = StrategySpec(name="b", policy="greedy", ranking="every-step")  # the default, spelled out
    c = StrategySpec(name="a", policy="greedy", ranking="once")
    assert a.fingerprint() == b.fingerprint()
    assert a.fingerprint() != c.fingerprint()


def test_editing_a_template_file_makes_another_strategy(tmp_path: Path) -> None:
    t = tmp_path / "mine.j2"
    t.write_text("Rank the goals {{ letters }}.\n")
    before = StrategySpec(policy="llm", template=str(t)).fingerprint()
    t.write_text("Rank these goals: {{ letters }}.\n")
    assert StrategySpec(policy="llm", template=str(t)).fingerprint() != before


def _bench(*args: str) -> dict:
    res = CliRunner().invoke(cli, ["bench", "--worlds", "6", "--workers", "1",
                                   "--strategies", "optimal,greedy", "--json", *args])
    assert res.exit_code == 0, res.output
    return json.loads(res.output)["strategies"]


def test_paper_numbers_only_beside_paper_worlds() -> None:
    assert _bench()["optimal"]["paper"] == 13.93
    assert _bench()["greedy"]["paper"] == 17.93
    assert _bench("--preset", "rooms-32")["optimal"]["paper"] is None
    assert _bench("--size", "30")["greedy"]["paper"] is None
