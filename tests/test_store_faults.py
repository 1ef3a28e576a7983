"""The results store under faults: foreign, garbage, truncated and empty files, read-only copies,
a full disk, a read-only file system, a killed run and two concurrent runs.

Every fault must end in one line ``error: ...`` and exit code 2 (never a traceback), a file that
is not a goalassign store must never be written to, and a run that could not write must be
recorded as failed and resume cleanly. The disk-full and read-only-file-system cases mount a
small tmpfs and so run only as root; they are skipped with a message otherwise.
"""

from __future__ import annotations

import hashlib
import os
import signal
import sqlite3
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

EXPERIMENT = """
worlds: {{preset: paper, count: {count}, seed: 3}}
strategies:
  - {{name: optimal, policy: optimal}}
  - {{name: greedy, policy: greedy}}
  - {{name: random, policy: random}}
record_steps: {steps}
"""


def experiment(tmp: Path, count: int = 40, steps: str = "none") -> Path:
    p = tmp / f"exp-{count}-{steps}.yaml"
    p.write_text(EXPERIMENT.format(count=count, steps=steps))
    return p


def cli(*args: str | Path, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-c", "from goalassign.cli import main; main()", *map(str, args)],
                          capture_output=True, text=True, timeout=timeout)


def one_line_error(proc: subprocess.CompletedProcess[str], *needles: str) -> str:
    """Assert exit 2 with exactly one ``error:`` line and no traceback; return that line."""
    assert proc.returncode == 2, (proc.returncode, proc.stderr[-2000:])
    assert "Traceback" not in proc.stderr, proc.stderr[-2000:]
    errors = [ln for ln in proc.stderr.splitlines() if ln.startswith("error:")]
    assert len(errors) == 1 and len(errors[0]) < 300, proc.stderr[-2000:]
    for n in needles:
        assert n in errors[0], errors[0]
    return errors[0]


def rows(db: Path, sql: str) -> list[tuple[object, ...]]:
    con = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
    try:
        return con.execute(sql).fetchall()
    finally:
        con.close()


def digest(folder: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir())}


READERS = (("report",), ("export",), ("replay", "--world", "w00000", "--strategy", "greedy"))


def reader(cmd: tuple[str, ...], folder: Path, tmp: Path) -> subprocess.CompletedProcess[str]:
    extra = ["--out", str(tmp / "r.html")] if cmd[0] == "replay" else ["--to", str(tmp / "x")] \
        if cmd[0] == "export" else []
    return cli(cmd[0], folder, *cmd[1:], *extra)


@pytest.fixture(scope="module")
def good_store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    tmp = tmp_path_factory.mktemp("good")
    proc = cli("run", experiment(tmp), "--out", tmp / "run", "--no-report", "--workers", "1")
    assert proc.returncode == 0, proc.stderr
    return tmp / "run"


# ------------------------------------------------------------------ files that are not our store


def test_foreign_sqlite_is_refused_and_never_written(tmp_path: Path) -> None:
    folder = tmp_path / "foreign"
    folder.mkdir()
    con = sqlite3.connect(folder / "results.sqlite")
    con.execute("CREATE TABLE mine (a)")
    con.execute("INSERT INTO mine VALUES (1)")
    con.commit()
    con.close()
    before = digest(folder)
    for cmd in READERS:
        one_line_error(reader(cmd, folder, tmp_path), "not a goalassign results store")
    one_line_error(cli("run", experiment(tmp_path), "--out", folder, "--no-report", "--workers", "1"),
                   "not a goalassign results store")
    assert digest(folder) == before  # not one byte written, no -wal/-shm left beside it


@pytest.mark.parametrize("kind", ["garbage", "truncated", "empty"])
def test_damaged_or_empty_store_is_one_line(kind: str, tmp_path: Path, good_store: Path) -> None:
    folder = tmp_path / kind
    folder.mkdir()
    data = (good_store / "results.sqlite").read_bytes()
    content = {"garbage": os.urandom(20_000), "truncated": data[: len(data) // 2], "empty": b""}[kind]
    (folder / "results.sqlite").write_bytes(content)
    for cmd in READERS:
        one_line_error(reader(cmd, folder, tmp_path))
    run = cli("run", experiment(tmp_path), "--out", folder, "--no-report", "--workers", "1")
    if kind == "empty":
        assert run.returncode == 0, run.stderr  # a 0-byte file is a new store, not someone's data
        assert rows(folder / "results.sqlite", "SELECT COUNT(*) FROM episodes") == [(120,)]
    else:
        one_line_error(run)
        assert (folder / "results.sqlite").read_bytes() == content


def test_out_under_a_regular_file(tmp_path: Path) -> None:
    (tmp_path / "plain").write_text("x")
    one_line_error(cli("run", experiment(tmp_path), "--out", tmp_path / "plain" / "out", "--no-report"),
                   "not a folder")


def test_store_has_application_id_and_readers_do_not_write(good_store: Path, tmp_path: Path) -> None:
    db = good_store / "results.sqlite"
    con = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
    from goalassign.experiment.store import APPLICATION_ID, SCHEMA_VERSION

    assert con.execute("PRAGMA application_id").fetchone()[0] == APPLICATION_ID
    assert con.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION
    con.close()
    # A copy is read by every reader without a byte written to it (SQLite may add an empty -wal and
    # its -shm index to read a WAL file); as root, permissions would not stop a write, so the
    # file itself is compared instead.
    copy = tmp_path / "ro"
    copy.mkdir()
    (copy / "results.sqlite").write_bytes(db.read_bytes())
    before = digest(copy)
    from goalassign.experiment.export import export_store
    from goalassign.experiment.store import Store
    from goalassign.replay import load_episode

    with Store(copy, create=False, readonly=True) as store:
        assert store.count() == 120
    export_store(copy, tmp_path / "exported")
    _, ep = load_episode(copy, world="w00000", strategy="greedy")
    assert ep.record.strategy == ep.title == "greedy"
    after = digest(copy)
    assert after["results.sqlite"] == before["results.sqlite"]
    wal = copy / "results.sqlite-wal"
    assert not wal.exists() or wal.stat().st_size == 0


def test_meta_of_any_yaml_type_is_stored(tmp_path: Path) -> None:
    worlds = tmp_path / "worlds"
    worlds.mkdir()
    (worlds / "dated.yaml").write_text("size: 6\nagents: [[0, 0], [5, 5]]\ngoals: [[0, 5], [5, 0]]\n"
                                       "meta: {when: 2020-01-01, tags: [a, 1], 7: seven}\n")
    exp = tmp_path / "exp.yaml"
    exp.write_text("worlds: {dir: worlds}\nstrategies: [{name: greedy, policy: greedy}]\n")
    done = cli("run", exp, "--out", tmp_path / "out", "--no-report", "--workers", "1")
    assert done.returncode == 0, done.stderr
    import json

    (scenario,) = rows(tmp_path / "out" / "results.sqlite", "SELECT scenario FROM worlds")[0]
    assert json.loads(str(scenario))["meta"] == {"when": "2020-01-01", "tags": ["a", 1], "7": "seven"}
    assert rows(tmp_path / "out" / "results.sqlite", "SELECT status FROM runs") == [("finished",)]


# ------------------------------------------------------------------ runs: killed, concurrent


def test_killed_run_is_marked_interrupted(tmp_path: Path) -> None:
    out = tmp_path / "killed"
    exp = experiment(tmp_path, count=3000)
    proc = subprocess.Popen([sys.executable, "-c", "from goalassign.cli import main; main()", "run", str(exp),
                             "--out", str(out), "--no-report", "--workers", "1"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    db = out / "results.sqlite"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        try:
            if db.exists() and rows(db, "SELECT COUNT(*) FROM episodes")[0][0] > 0:
                break
        except sqlite3.OperationalError:
            pass
        time.sleep(0.1)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert rows(db, "SELECT status, pid FROM runs") == [("running", proc.pid)]
    from goalassign.experiment.store import Store

    with Store(out, create=False, readonly=True) as store:  # a reader reports it without writing
        assert [r["status"] for r in store.runs()] == ["interrupted"]
    assert rows(db, "SELECT status FROM runs") == [("running",)]
    with Store(out):  # the next writable open records it
        pass
    (status, written), = rows(db, "SELECT status, episodes_written FROM runs")
    assert status == "interrupted" and written == rows(db, "SELECT COUNT(*) FROM episodes")[0][0] > 0


def test_concurrent_runs_report_what_is_stored(tmp_path: Path) -> None:
    out = tmp_path / "both"
    exp = experiment(tmp_path, count=200)
    cmd = [sys.executable, "-c", "from goalassign.cli import main; main()", "run", str(exp), "--out", str(out),
           "--no-report", "--workers", "1"]
    procs = [subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for _ in range(2)]
    results = [p.communicate(timeout=300) for p in procs]
    assert all(p.returncode == 0 for p in procs), results
    for _, err in results:
        assert "(600 of 600 stored" in err, err
    assert rows(out / "results.sqlite", "SELECT COUNT(*), COUNT(DISTINCT world || strategy || trial) FROM episodes") \
        == [(600, 600)]
    written = [int(err.split("finished: ")[1].split(" ")[0]) for _, err in results]
    assert sum(written) == 600


# ------------------------------------------------------------------ full disk and read-only fs (root)


@pytest.fixture()
def tmpfs(tmp_path: Path) -> Iterator[Path]:
    if os.geteuid() != 0:
        pytest.skip("mounting a small tmpfs for the disk-full and read-only cases needs root")
    mnt = tmp_path / "mnt"
    mnt.mkdir()
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(mnt)], capture_output=True,
                          text=True)
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {done.stderr.strip()[:100]}")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=False)


def remount(mnt: Path, opts: str) -> None:
    subprocess.run(["mount", "-o", f"remount,{opts}", str(mnt)], check=True)


def test_disk_full_run_is_failed_then_resumes(tmpfs: Path, tmp_path: Path) -> None:
    exp = experiment(tmp_path, count=400, steps="all")
    out = tmpfs / "run"
    line = one_line_error(cli("run", exp, "--out", out, "--no-report", "--workers", "1"), "no space left")
    assert "resumes" in line
    db = out / "results.sqlite"
    ((status, written),) = rows(db, "SELECT status, episodes_written FROM runs")
    stored = rows(db, "SELECT COUNT(*) FROM episodes")[0][0]
    assert status == "failed" and written == stored and 0 < stored < 1200
    # generate, report and export on the full disk: one line each.
    one_line_error(cli("generate", "--preset", "paper", "--count", "300", "--out", tmpfs / "worlds"))
    assert not list((tmpfs / "worlds").glob("*.yaml"))  # no partial set of worlds left behind
    one_line_error(cli("report", out))
    one_line_error(cli("export", out))
    # With room again the same command resumes: every episode once, the first run still 'failed'.
    remount(tmpfs, "size=64m")
    done = cli("run", exp, "--out", out, "--no-report", "--workers", "1")
    assert done.returncode == 0, done.stderr
    assert f"{stored} already stored" in done.stderr
    assert rows(db, "SELECT COUNT(*), COUNT(DISTINCT world || strategy || trial) FROM episodes") == [(1200, 1200)]
    assert [r[0] for r in rows(db, "SELECT status FROM runs ORDER BY id")] == ["failed", "finished"]
    # The resumed store holds the same results as one uninterrupted run.
    ref = tmp_path / "ref"
    assert cli("run", exp, "--out", ref, "--no-report", "--workers", "1").returncode == 0
    q = "SELECT world, strategy, trial, seed, makespan, failed, static_makespan FROM episodes ORDER BY 1, 2, 3"
    assert rows(db, q) == rows(ref / "results.sqlite", q)


def test_read_only_file_system(tmpfs: Path, tmp_path: Path) -> None:
    exp = experiment(tmp_path)
    out = tmpfs / "run"
    remount(tmpfs, "size=64m")
    assert cli("run", exp, "--out", out, "--no-report", "--workers", "1").returncode == 0
    remount(tmpfs, "ro")
    one_line_error(cli("run", exp, "--out", out, "--no-report"), "read-only")
    one_line_error(cli("run", exp, "--out", tmpfs / "new", "--no-report"), "read-only")
    # Readers still read a store on a read-only file system (export and replay write elsewhere).
    done = cli("export", out, "--to", tmp_path / "exported")
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "exported" / "episodes.csv").read_text().count("\n") == 121
    done = cli("replay", out, "--world", "w00001", "--strategy", "greedy", "--out", tmp_path / "r.html")
    assert done.returncode == 0, done.stderr
    one_line_error(cli("report", out), "read-only")
