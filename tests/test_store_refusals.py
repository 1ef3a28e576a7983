"""Damaged, foreign and meaningless stores are refused in one line and never touched (issue 21, item 5).

Every case starts from a real store written by ``goalassign run`` and damages a copy of it: its
bytes (bit flips in its pages, one byte), its tables (a foreign database with the same table
names) or its values (SQL that keeps the file valid but breaks what the schema means). Each
command then ends in one ``error:`` line, exit 2 and no traceback, and ``results.sqlite`` keeps
every byte (sha256 before and after); an empty ``-wal`` beside it is SQLite's own, to read a WAL file.
"""

from __future__ import annotations

import shutil
import sqlite3
from pathlib import Path

import pytest

from clihelp import one_line_error, run_main, sha
from goalassign.experiment.store import APPLICATION_ID, STORE_TABLES, Store, check_store

EXPERIMENT = """
worlds: {preset: paper, count: 3, seed: 3}
strategies:
  - {name: optimal, policy: optimal}
  - {name: greedy, policy: greedy}
"""


def untouched(folder: Path, before: str) -> None:
    """``results.sqlite`` has every byte it had, and SQLite left at most an empty -wal beside it."""
    assert sha(folder / "results.sqlite") == before
    wal = folder / "results.sqlite-wal"
    assert not wal.exists() or wal.stat().st_size == 0


@pytest.fixture(scope="module")
def exp_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    p = tmp_path_factory.mktemp("exp") / "exp.yaml"
    p.write_text(EXPERIMENT)
    return p


@pytest.fixture(scope="module")
def good(exp_file: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A finished store of 6 episodes (3 worlds x optimal, greedy), checkpointed into one file."""
    out = tmp_path_factory.mktemp("good") / "run"
    from goalassign.experiment import run_experiment

    summary = run_experiment(exp_file, out=out, workers=1, executor="inline", progress=False, log=lambda _: None)
    assert summary.written == 6
    return out


def copy_of(good: Path, tmp: Path, name: str) -> Path:
    folder = tmp / name
    folder.mkdir()
    shutil.copy(good / "results.sqlite", folder / "results.sqlite")
    return folder


def run_args(exp_file: Path, folder: Path) -> list[str]:
    return ["run", str(exp_file), "--out", str(folder), "--no-report", "--workers", "1"]


def readers(folder: Path, tmp: Path) -> dict[str, list[str]]:
    return {"report": ["report", str(folder)], "export": ["export", str(folder), "--to", str(tmp / "x")],
            "replay": ["replay", str(folder), "--world", "w00000", "--strategy", "greedy", "--out",
                       str(tmp / "r.html")]}


# ------------------------------------------------------------------ damaged bytes, foreign tables

def flip_page_headers(db: Path) -> None:
    """Flip every bit of the first byte (the b-tree page type) of every page after the first."""
    data = bytearray(db.read_bytes())
    page = int.from_bytes(data[16:18], "big")
    for off in range(page, len(data), page):
        data[off] ^= 0xFF
    db.write_bytes(bytes(data))


def flip_one_page(db: Path) -> None:
    """Flip the bits of the cell-pointer area of the last page only (an index or table page)."""
    data = bytearray(db.read_bytes())
    page = int.from_bytes(data[16:18], "big")
    last = len(data) - page
    for off in range(last + 8, last + 24):
        data[off] ^= 0x5A
    db.write_bytes(bytes(data))


def one_byte(db: Path) -> None:
    db.write_bytes(b"x")


def foreign_same_tables(db: Path) -> None:
    """Another program's database with the six table names of a goalassign store, other columns."""
    db.unlink()
    con = sqlite3.connect(db)
    for t in sorted(STORE_TABLES):
        con.execute(f"CREATE TABLE {t} (id INTEGER PRIMARY KEY, payload TEXT)")
        con.execute(f"INSERT INTO {t} (payload) VALUES ('theirs')")
    con.commit()
    con.close()


BYTE_DAMAGE = {
    "bit-flips-every-page": (flip_page_headers, "damaged"),
    "bit-flips-one-page": (flip_one_page, "damaged"),
    "one-byte-file": (one_byte, "not a goalassign results store"),
    "foreign-same-table-names": (foreign_same_tables, "not a goalassign results store"),
}


@pytest.mark.parametrize("case", sorted(BYTE_DAMAGE))
def test_damaged_or_foreign_file_is_refused_untouched(case: str, good: Path, exp_file: Path, tmp_path: Path,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    folder = copy_of(good, tmp_path, case)
    damage, needle = BYTE_DAMAGE[case]
    damage(folder / "results.sqlite")
    before = sha(folder / "results.sqlite")
    one_line_error(*run_main(run_args(exp_file, folder), capsys)[::2], needle)
    untouched(folder, before)
    for args in readers(folder, tmp_path).values():
        one_line_error(*run_main(args, capsys)[::2])
        untouched(folder, before)
    if case == "foreign-same-table-names":  # no ALTER TABLE, no application id: still theirs
        con = sqlite3.connect(f"file:{folder / 'results.sqlite'}?mode=ro", uri=True)
        assert [r[1] for r in con.execute("PRAGMA table_info(runs)")] == ["id", "payload"]
        assert con.execute("PRAGMA application_id").fetchone()[0] == 0
        con.close()


# ------------------------------------------------------------------ valid files, meaningless values

VALUE_DAMAGE = {
    "null-makespan": ("UPDATE episodes SET makespan=NULL WHERE strategy='greedy'", "makespan"),
    "text-makespan": ("UPDATE episodes SET makespan='fast' WHERE strategy='greedy'", "makespan"),
    "negative-collisions": ("UPDATE episodes SET collisions=-3", "collisions"),
    "failed-not-a-flag": ("UPDATE episodes SET failed='maybe'", "failed"),
    "scenario-size-minus-one": ("UPDATE worlds SET scenario=json_set(scenario, '$.size', -1)", "scenario"),
    "size-column-minus-one": ("UPDATE worlds SET size=-1", "size"),
    "scenario-not-json": ("UPDATE worlds SET scenario='{size: 20'", "scenario"),
    "options-not-json": ("UPDATE strategies SET options='[1,2'", "options"),
    "options-a-list": ("UPDATE strategies SET options='[1,2]'", "options"),
    "stats-a-list": ("UPDATE episodes SET stats='[]'", "stats"),
    "arrivals-not-json": ("UPDATE episodes SET arrivals='[1,2'", "arrivals"),
    "worlds-emptied": ("DELETE FROM worlds", "worlds table"),
    "strategies-emptied": ("DELETE FROM strategies", "strategies table"),
    "run-experiment-not-json": ("UPDATE runs SET experiment='{oops'", "experiment"),
    "run-title-a-number": ("UPDATE runs SET experiment=json_set(experiment, '$.title', 5)", "experiment"),
    "options-not-a-strategy": ("UPDATE strategies SET options='{\"policy\": \"nope\"}'", "options"),
    "stats-counter-text": ("UPDATE episodes SET stats=json_set(stats, '$.calls', 'many')", "stats"),
    "call-tokens-text": ("INSERT INTO calls (world, strategy, trial, seq, prompt_tokens) "
                         "VALUES ('w00000', 'greedy', 0, 0, 'many')", "prompt_tokens"),
}


@pytest.mark.parametrize("case", sorted(VALUE_DAMAGE))
def test_values_that_break_the_schema_are_one_line(case: str, good: Path, exp_file: Path, tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    folder = copy_of(good, tmp_path, case)
    sql, column = VALUE_DAMAGE[case]
    con = sqlite3.connect(folder / "results.sqlite")
    con.execute(sql)
    con.commit()
    con.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    con.close()
    before = sha(folder / "results.sqlite")
    for name, args in readers(folder, tmp_path).items():
        line = one_line_error(*run_main(args, capsys)[::2], "damaged", column)
        assert "TypeError" not in line, name
        untouched(folder, before)
    assert not (tmp_path / "x").exists()  # export wrote nothing
    one_line_error(*run_main(run_args(exp_file, folder), capsys)[::2], "damaged")
    untouched(folder, before)


# ------------------------------------------------------------------ an intact store, refused commands


def test_refused_commands_change_no_byte_of_an_intact_store(good: Path, exp_file: Path, tmp_path: Path,
                                                            capsys: pytest.CaptureFixture[str]) -> None:
    folder = copy_of(good, tmp_path, "intact")
    before = sha(folder / "results.sqlite")
    other = tmp_path / "other.yaml"
    cases = {
        "other options": EXPERIMENT.replace("policy: optimal}", "policy: optimal, execution: reference}"),
        "different world": EXPERIMENT.replace("seed: 3", "seed: 4"),
        "another policy seed": EXPERIMENT + "seed: 99\n",
    }
    for what, text in cases.items():
        other.write_text(text)
        line = one_line_error(*run_main(run_args(other, folder), capsys)[::2])
        assert {"other options": "other options", "different world": "different world",
                "another policy seed": "another policy seed"}[what] in line
        untouched(folder, before)
    one_line_error(*run_main(["report", str(folder), "--study", str(tmp_path / "nonexistent")], capsys)[::2],
                   "study")
    untouched(folder, before)
    # and the same store still resumes: nothing to run, every episode there
    code, _, err = run_main(run_args(exp_file, folder), capsys)
    assert code == 0 and "6 already stored, 0 to run" in err, err


def test_a_store_from_before_the_application_id_still_reads_and_resumes(good: Path, exp_file: Path, tmp_path: Path,
                                                                        capsys: pytest.CaptureFixture[str]) -> None:
    """A schema-1 store (no application id, no runs.pid/host, no errors table) reads, then upgrades on resume."""
    folder = copy_of(good, tmp_path, "schema1")
    db = folder / "results.sqlite"
    con = sqlite3.connect(db)
    con.execute("ALTER TABLE runs DROP COLUMN pid")
    con.execute("ALTER TABLE runs DROP COLUMN host")
    con.execute("DROP TABLE errors")
    con.execute("PRAGMA application_id=0")
    con.execute("PRAGMA user_version=0")
    con.commit()
    con.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    con.close()
    before = sha(db)
    # a reader never upgrades it: not even one whose other input is then refused
    one_line_error(*run_main(["report", str(folder), "--study", str(tmp_path / "nonexistent")], capsys)[::2],
                   "study")
    untouched(folder, before)
    code, out, err = run_main(["export", str(folder), "--to", str(tmp_path / "exported")], capsys)
    assert code == 0, err
    assert (tmp_path / "exported" / "episodes.csv").read_text().count("\n") == 7
    untouched(folder, before)
    code, _, err = run_main(run_args(exp_file, folder), capsys)
    assert code == 0 and "6 already stored" in err, err
    con = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
    assert con.execute("PRAGMA application_id").fetchone()[0] == APPLICATION_ID
    assert {"pid", "host"} <= {r[1] for r in con.execute("PRAGMA table_info(runs)")}
    assert check_store(con) is None
    con.close()


def test_a_zero_byte_file_is_a_new_store_and_a_one_byte_file_is_not(tmp_path: Path) -> None:
    empty, one = tmp_path / "empty", tmp_path / "one"
    for folder, content in ((empty, b""), (one, b"\0")):
        folder.mkdir()
        (folder / "results.sqlite").write_bytes(content)
    with Store(empty) as store:
        assert store.count() == 0
    with pytest.raises(Exception, match="not a goalassign results store"):
        Store(one)
    assert (one / "results.sqlite").read_bytes() == b"\0"


# ------------------------------------------------------------------ what a run reads: world files, Ray


def test_two_files_of_one_world_id_are_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    worlds = tmp_path / "worlds"
    worlds.mkdir()
    world = "size: 6\nagents: [[0, 0], [5, 5]]\ngoals: [[0, 5], [5, 0]]\n"
    (worlds / "a.yaml").write_text(world)
    (worlds / "a.json").write_text('{"size": 6, "agents": [[0, 0], [5, 5]], "goals": [[0, 5], [5, 0]]}')
    exp = tmp_path / "exp.yaml"
    exp.write_text("worlds: {dir: worlds}\nstrategies: [{name: greedy, policy: greedy}]\n")
    one_line_error(*run_main(run_args(exp, tmp_path / "out"), capsys)[::2], "a.json", "a.yaml", "'a'")
    assert not (tmp_path / "out").exists()


def test_ray_client_address_without_ray_client_is_one_line(exp_file: Path, tmp_path: Path,
                                                           capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("ray")
    from ray._private.utils import get_ray_client_dependency_error

    if get_ray_client_dependency_error() is None:
        pytest.skip("ray[client] is installed here: a ray:// address would be tried for real")
    args = [*run_args(exp_file, tmp_path / "out"), "--executor", "ray", "--ray-address", "ray://127.0.0.1:1"]
    one_line_error(*run_main(args, capsys)[::2], "ray[client]")
    assert not (tmp_path / "out").exists()


def test_values_python_writes_still_read(good: Path, tmp_path: Path) -> None:
    """NaN and Infinity (Python's json writes them; RFC 8259 has no such numbers) are not damage."""
    folder = copy_of(good, tmp_path, "nan")
    con = sqlite3.connect(folder / "results.sqlite")
    con.execute("""UPDATE episodes SET stats='{"service_mean": NaN, "throughput_100": Infinity, "x": -Infinity}'""")
    con.commit()
    assert check_store(con) is None
    con.close()
    with Store(folder, create=False, readonly=True) as store:
        assert store.count() == 6
