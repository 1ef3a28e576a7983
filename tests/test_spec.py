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


#: Fingerprints of classical strategies as stored runs hold them (computed before the spec's fields were
#: generated from goalassign.vocab.STRATEGY_OPTIONS): a change here would orphan every stored run.
STORED_FINGERPRINTS = [
    ({'policy': 'optimal'}, '2aab7ea228cc4508'),
    ({'policy': 'min-sum'}, 'b5368228f0e60675'),
    ({'policy': 'greedy'}, '44b3785d7e5ae7d3'),
    ({'policy': 'random'}, '736cd195342b318d'),
    ({'policy': 'auction'}, '14e8b7de2dbb8787'),
    ({'policy': 'cbaa'}, 'bf06187e6fd5f7fb'),
    ({'policy': 'bottleneck'}, '010b9f15368b7bac'),
    ({'policy': 'greedy', 'ranking': 'once'}, 'aee6ea860d612c54'),
    ({'policy': 'greedy', 'execution': 'mapf', 'mapf_solver': 'pibt'}, '7ef22918666f7648'),
    ({'policy': 'greedy', 'protocol': 'negotiate'}, '75afd3878e6537a3'),
    ({'policy': 'greedy', 'protocol': 'negotiate', 'rounds': 3, 'message_tokens': 10}, '24a7caa66467be60'),
    ({'policy': 'greedy', 'view_radius': 3, 'goals_known': True}, '2bfe22db081bd9ec'),
    ({'policy': 'greedy', 'stream_goals': 5, 'stream_rate': 2.0}, '459d7a2e73a924a2'),
    ({'policy': 'greedy', 'stream_goals': 5, 'stream_rate': 2}, '459d7a2e73a924a2'),
    ({'policy': 'greedy', 'ranking': 'once', 'lost_target': 'walk'}, '6cc6b67fbad1d877'),
    ({'policy': 'random', 'information': 'restricted'}, '2d517ebc5a8d7e36'),
    ({'policy': 'greedy', 'max_steps': 50}, 'd22d97ece045e90d'),
    ({'policy': 'auction', 'protocol': 'two-round', 'execution': 'strict'}, '029e7a4baef6ab3b'),
]


def test_stored_fingerprints_do_not_change() -> None:
    for data, fingerprint in STORED_FINGERPRINTS:
        assert StrategySpec(**data).fingerprint() == fingerprint, data


def test_spec_defaults_and_bounds_come_from_the_vocabulary() -> None:
    """Every field's description, default and bounds are the vocabulary's table, and the resolved defaults
    are its DEFAULT_* constants (the one place they are written)."""
    from goalassign import vocab

    assert set(StrategySpec.model_fields) == set(vocab.STRATEGY_OPTIONS)
    for name, info in vocab.STRATEGY_OPTIONS.items():
        field = StrategySpec.model_fields[name]
        assert field.description == info.described(), name
        assert field.is_required() == info.required and (info.required or field.default == info.default), name
    spec = StrategySpec(policy="llm", protocol="negotiate")
    assert spec.resolved_negotiation() == (vocab.DEFAULT_ROUNDS, vocab.DEFAULT_MESSAGE_TOKENS) == (1, 64)
    assert spec.resolved_timeout() == vocab.DEFAULT_TIMEOUT == 120.0
    assert spec.resolved_max_retries() == vocab.DEFAULT_MAX_RETRIES == 3
    assert StrategySpec(policy="greedy", ranking="once").resolved_lost_target() == vocab.DEFAULT_LOST_TARGET
    assert StrategySpec(policy="greedy").mapf_solver == vocab.DEFAULT_MAPF_SOLVER
    assert StrategySpec(policy="greedy").max_steps == vocab.DEFAULT_MAX_STEPS


def test_experiment_file_values_outside_the_bounds_are_refused(tmp_path: Path) -> None:
    """The same bounds hold in experiment files: infinite or NaN floats, huge retries, empty strings, a
    string where a boolean belongs."""
    import pytest

    from goalassign.errors import InputError
    from goalassign.experiment.config import load_experiment

    for option, message in [("timeout: .inf", "timeout"), ("timeout: .nan", "timeout"),
                            ("temperature: .nan", "temperature"), ("max_retries: 1000000", "max_retries"),
                            ("template: ''", "template"), ("base_url: ''", "base_url"),
                            ("image: 'yes'", "image"), ("llm_seed: -1", "llm_seed")]:
        f = tmp_path / "e.yaml"
        f.write_text("worlds: {preset: paper, count: 1}\nstrategies:\n"
                     f"  - {{name: m, policy: llm, {option}}}\n")
        with pytest.raises(InputError, match=message):
            load_experiment(f)


def test_experiment_numbers_are_bounded(tmp_path: Path) -> None:
    """Seeds fit the store's 64-bit integers and world counts and limits stay within the generator's."""
    import pytest

    from goalassign.errors import InputError
    from goalassign.experiment.config import load_experiment

    for text, message in [("worlds: {preset: paper, seed: 9223372036854775808}", "worlds.seed"),
                          ("worlds: {preset: paper, count: 1000001}", "worlds.count"),
                          ("worlds: {preset: paper, first: 100000000000000000000}", "worlds.first"),
                          ("worlds: {preset: paper}\nseed: -1", "seed"),
                          ("worlds: {preset: paper}\nllm_worlds: 100000000000000000000", "llm_worlds")]:
        f = tmp_path / "e.yaml"
        f.write_text(text + "\nstrategies: [{name: g, policy: greedy}]\n")
        with pytest.raises(InputError, match=message):
            load_experiment(f)
