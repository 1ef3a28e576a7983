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


def test_paper_numbers_not_beside_non_paper_settings() -> None:
    from goalassign.bench import paper_key

    assert paper_key(StrategySpec(policy="greedy")) == "greedy"
    assert paper_key(StrategySpec(policy="greedy", max_steps=50)) is None
    assert paper_key(StrategySpec(policy="greedy", execution="mapf")) is None
    assert paper_key(StrategySpec(policy="random", information="restricted")) is None


def test_scenario_too_large_for_distance_fields_is_an_input_error() -> None:
    import numpy as np
    import pytest

    from goalassign.distance import Distances
    from goalassign.errors import InputError
    from goalassign.world import Scenario

    n, k = 4096, 400  # 400 fields of 4096x4096 int16 (its diameter is 8190) = 12.5 GiB
    cells = np.arange(2 * k)
    sc = Scenario(n, np.stack([cells[:k] // n, cells[:k] % n], 1), np.stack([cells[k:] // n, cells[k:] % n], 1),
                  np.zeros((n, n), dtype=bool))
    with pytest.raises(InputError, match=r"need 12\.\d GiB of int16 distance fields; the limit here is \d"):
        Distances(sc)


def test_generate_writes_nothing_when_a_later_world_cannot_be_drawn(tmp_path: Path, monkeypatch) -> None:
    import goalassign.cli.core as core
    from goalassign.errors import InputError
    from goalassign.generate import GenerationError

    real = core.generate_one

    def flaky(spec, seed, index):  # world 0 draws fine, world 1 never does
        if index == 1:
            raise GenerationError("no world with every goal reachable")
        return real(spec, seed, index)

    monkeypatch.setattr(core, "generate_one", flaky)
    out = tmp_path / "w"
    res = CliRunner().invoke(cli, ["generate", "--count", "3", "--out", str(out)])
    assert isinstance(res.exception, InputError)
    assert not list(out.glob("*.yaml"))


def test_integer_options_are_strict() -> None:
    """``max_steps: true`` in an experiment file is an error, not 1 (a bool is not a number)."""
    import pytest
    from pydantic import ValidationError

    for field in ("max_steps", "max_tokens", "max_retries", "concurrency", "llm_seed", "n_ctx"):
        with pytest.raises(ValidationError, match="valid integer"):
            StrategySpec(policy="llm", **{field: True})
