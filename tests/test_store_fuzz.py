"""Hypothesis fuzzing of the results store's rows: any value in any column is read, or refused in one line.

A real store written by ``goalassign run`` gets one arbitrary value (a number of any size, a float,
text, bytes, NULL, broken or wrong-shaped JSON) in one column of one row, written with SQL, so the
file stays a valid SQLite database. Reading it as ``report`` and ``export`` do (the report's table,
provenance and notes; every export file) must then either work or raise the store's one-line
:class:`~goalassign.errors.InputError`: never another exception, and never a changed byte.
"""

from __future__ import annotations

import hashlib
import shutil
import sqlite3
import tempfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from goalassign.errors import InputError
from goalassign.experiment.export import export_store
from goalassign.report import read_inputs

EXPERIMENT = """
worlds: {preset: paper, count: 2, seed: 5}
strategies:
  - {name: optimal, policy: optimal}
  - {name: greedy, policy: greedy}
"""

#: Every column a reader reads, as (table, column).
COLUMNS = [("episodes", c) for c in (
    "world", "strategy", "trial", "seed", "agents", "execution", "ranking", "makespan", "failed", "collisions",
    "static_makespan", "optimal_makespan", "sum_of_costs", "calls", "prompt_tokens", "completion_tokens",
    "cost_usd", "error", "wall_s", "run_id", "initial_targets", "arrivals", "finished_on", "stats")] + [
    ("worlds", c) for c in ("world", "position", "agents", "size", "hash", "scenario")] + [
    ("strategies", c) for c in ("name", "fingerprint", "policy", "options", "configured", "model_used",
                                "fallback", "note", "position", "world_limit", "skipped")] + [
    ("runs", c) for c in ("status", "experiment", "argv", "notes", "workers", "pid", "host", "started")]

JSONISH = st.sampled_from(["[1,2", "{}", "[]", "null", '"x"', "1e999", '{"policy": "nope"}', '{"size": -1}',
                           '[[0, 0], "x"]', '{"a": [1, {"b": null}]}', "NaN", "", '{"calls": "many"}',
                           '{"title": 5}', '{"policy": "greedy", "ranking": 3}', '{"service_max": [1]}'])
VALUES = st.one_of(st.none(), st.integers(min_value=-(2**63), max_value=2**63 - 1), st.floats(),
                   st.text(max_size=12), st.binary(max_size=8), JSONISH)


@pytest.fixture(scope="module")
def good(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from goalassign.experiment import run_experiment

    root = tmp_path_factory.mktemp("fuzz")
    (root / "exp.yaml").write_text(EXPERIMENT)
    out = root / "run"
    assert run_experiment(root / "exp.yaml", out=out, workers=1, executor="inline", progress=False,
                          log=lambda _: None).written == 4
    return out


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(column=st.sampled_from(COLUMNS), value=VALUES, all_rows=st.booleans())
def test_any_stored_value_is_read_or_refused_in_one_line(good: Path, column: tuple[str, str], value: object,
                                                         all_rows: bool) -> None:
    table, col = column
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "store"
        folder.mkdir()
        shutil.copy(good / "results.sqlite", folder / "results.sqlite")
        con = sqlite3.connect(folder / "results.sqlite")
        try:
            con.execute(f"UPDATE {table} SET {col}=?" + ("" if all_rows else " WHERE rowid=(SELECT MIN(rowid) "
                                                         f"FROM {table})"), (value,))
            con.commit()
            con.execute("PRAGMA wal_checkpoint(TRUNCATE)")
        except sqlite3.IntegrityError:
            return  # a NOT NULL or key column: SQLite itself refuses the damage
        finally:
            con.close()
        before = hashlib.sha256((folder / "results.sqlite").read_bytes()).hexdigest()
        for read in (lambda: read_inputs(folder, n_boot=100, extra_rows=None),
                     lambda: export_store(folder, Path(tmp) / "x")):
            try:
                read()
            except InputError as exc:
                assert "\n" not in str(exc) and len(str(exc)) < 300
        assert hashlib.sha256((folder / "results.sqlite").read_bytes()).hexdigest() == before
