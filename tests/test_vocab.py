"""One vocabulary: the spec, the CLI and the policies offer the options goalassign.vocab defines."""

from __future__ import annotations

import json
import subprocess
import sys
from typing import get_args

import click
import pytest

from goalassign import vocab
from goalassign.cli import cli
from goalassign.policies import REGISTRY, policy_class
from goalassign.spec import StrategySpec


def test_every_policy_name_has_defaults() -> None:
    """Every policy name is registered and has its defaults in the vocabulary (the one place they live:
    the policy classes carry none), which a strategy that names no ranking or execution runs with."""
    assert set(vocab.POLICY_DEFAULTS) == set(vocab.POLICY_NAMES) == set(REGISTRY)
    for name in vocab.POLICY_NAMES:
        if name == "llm":  # the class needs the llm extra's imports only, not a model
            pytest.importorskip("jinja2")
        cls = policy_class(name)
        assert cls.name == name
        assert not hasattr(cls, "default_ranking") and not hasattr(cls, "default_execution"), name
        d = vocab.policy_defaults(name)
        assert d.ranking in vocab.RANKINGS and d.execution in vocab.EXECUTIONS, name
        spec = StrategySpec(policy=name)
        assert (spec.resolved_ranking(), spec.resolved_execution()) == (d.ranking, d.execution)
        # Static scoring is exactly the policies whose default execution is static.
        assert d.static_scoring == (d.execution == "static")


def test_unknown_policy_is_a_value_error() -> None:
    with pytest.raises(ValueError, match="unknown policy 'nope'; choose from optimal"):
        vocab.policy_defaults("nope")


@pytest.mark.parametrize(("field", "literal"), [
    ("policy", vocab.PolicyName), ("ranking", vocab.RankingMode), ("execution", vocab.Execution),
    ("protocol", vocab.ProtocolMode), ("information", vocab.Information), ("lost_target", vocab.LostTarget),
    ("mapf_solver", vocab.MapfSolver), ("backend", vocab.Backend), ("on_bad_answer", vocab.OnBadAnswer),
    ("others", vocab.Others), ("structured", vocab.Structured),
])
def test_spec_fields_use_the_vocabulary(field: str, literal: object) -> None:
    schema = StrategySpec.model_json_schema()["properties"][field]
    options = schema.get("enum") or next(a["enum"] for a in schema["anyOf"] if "enum" in a)
    assert tuple(options) == get_args(literal)


def test_cli_choices_come_from_the_vocabulary() -> None:
    simulate = cli.commands["simulate"]
    choices = {p.name: tuple(p.type.choices) for p in simulate.params if isinstance(p.type, click.Choice)}
    assert choices["strategy"] == vocab.POLICY_NAMES
    assert choices["ranking"] == vocab.RANKINGS
    assert choices["execution"] == vocab.EXECUTIONS
    assert choices["protocol"] == vocab.PROTOCOLS
    assert choices["information"] == vocab.INFORMATIONS
    assert choices["mapf_solver"] == vocab.MAPF_SOLVERS
    assert choices["structured"] == vocab.STRUCTURED_MODES


def test_spec_imports_no_policy_module() -> None:
    """The spec reads defaults from the vocabulary: no spec -> policies import (the circle is gone)."""
    code = "import goalassign.spec, sys, json; print(json.dumps(sorted(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    mods = set(json.loads(out.stdout.strip().splitlines()[-1]))
    assert "goalassign.vocab" in mods
    assert not {m for m in mods if m.startswith("goalassign.policies")}
    spec = StrategySpec(policy="optimal")
    assert spec.options()["execution"] == "static" and spec.options()["ranking"] == "once"


def test_simulator_rejects_words_outside_the_vocabulary() -> None:
    from goalassign.execution import run_episode
    from goalassign.policies.classical import Greedy
    from goalassign.world import Scenario

    sc = Scenario.from_dict({"size": 4, "agents": [[0, 0]], "goals": [[3, 3]], "obstacles": []})
    with pytest.raises(ValueError, match="unknown execution 'walk'; choose from reference, static, strict, mapf, pibt"):
        run_episode(sc, Greedy(), execution="walk")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="unknown lost_target 'run'; choose from stand, walk"):
        run_episode(sc, Greedy(), lost_target="run")  # type: ignore[arg-type]
    assert json.dumps(run_episode(sc, Greedy()).makespan) == "6"
