"""The study store's protections: damaged files refused in one line and left as they are, a
schema-1 study migrated forward, a huge CSV field, `study serve` with a bad host or a busy port."""

from __future__ import annotations

import hashlib
import json
import shutil
import socket
import sqlite3
from collections.abc import Callable
from pathlib import Path

import pytest

from goalassign.study.config import parse_study
from goalassign.study.create import create_study
from goalassign.study.store import APPLICATION_ID, SCHEMA_VERSION
from studyhelp import links, run_main

#: The schema of the first study stores (goalassign before the online studies), as they were written.
V1_SCHEMA = """
CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT);
CREATE TABLE worlds (world TEXT PRIMARY KEY, position INTEGER NOT NULL, practice INTEGER NOT NULL DEFAULT 0,
    agents INTEGER NOT NULL, scenario TEXT NOT NULL);
CREATE TABLE participants (id TEXT PRIMARY KEY, token TEXT UNIQUE, condition TEXT NOT NULL, team TEXT NOT NULL,
    world_order TEXT NOT NULL, source TEXT NOT NULL DEFAULT 'link', position INTEGER NOT NULL);
CREATE TABLE tasks (id INTEGER PRIMARY KEY AUTOINCREMENT,
    participant TEXT NOT NULL REFERENCES participants(id), position INTEGER NOT NULL,
    world TEXT NOT NULL REFERENCES worlds(world), agent INTEGER, team TEXT NOT NULL,
    practice INTEGER NOT NULL DEFAULT 0, shown_at REAL, answered_at REAL, seconds REAL, answer TEXT,
    UNIQUE (participant, world, agent));
CREATE INDEX tasks_order ON tasks (participant, position);
CREATE INDEX tasks_episode ON tasks (team, world);
"""
V1_KEYS = {"title", "mode", "worlds", "participants", "seed", "conditions", "team_size", "agents_per_participant",
           "practice", "shuffle_worlds", "max_steps", "base_url"}


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest() if path.is_file() else "dir"


@pytest.fixture(scope="module")
def good(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("good") / "study"
    create_study(parse_study({"worlds": {"preset": "paper", "count": 2, "seed": 3}, "participants": 2}), out)
    return out


def _v1_copy(good: Path, dest: Path) -> Path:
    """A schema-1 study folder holding ``good``'s study (no application id, the old columns only)."""
    shutil.copytree(good, dest)
    (dest / "study.sqlite").unlink()
    con = sqlite3.connect(dest / "study.sqlite")
    try:
        con.executescript(V1_SCHEMA)
        con.execute("ATTACH ? AS n", (str(good / "study.sqlite"),))
        cfg = {k: v for k, v in json.loads(con.execute("SELECT value FROM n.meta WHERE key='config'").fetchone()[0])
               .items() if k in V1_KEYS}
        con.executemany("INSERT INTO meta VALUES (?, ?)", [("config", json.dumps(cfg)), ("schema_version", "1")])
        con.execute("INSERT INTO meta SELECT key, value FROM n.meta WHERE key IN ('admin_token', 'created')")
        con.execute("INSERT INTO worlds SELECT world, position, practice, agents, scenario FROM n.worlds")
        con.execute("INSERT INTO participants SELECT id, token, condition, team, world_order, source, position "
                    "FROM n.participants")
        con.execute("INSERT INTO tasks SELECT id, participant, position, world, agent, team, practice, shown_at, "
                    "answered_at, seconds, answer FROM n.tasks")
        con.commit()
        con.execute("DETACH n")
    finally:
        con.close()
    return dest


def test_a_schema_1_study_still_opens_and_is_migrated_forward(good: Path, tmp_path: Path) -> None:
    from starlette.testclient import TestClient

    from goalassign.study.app import build_app

    old = _v1_copy(good, tmp_path / "old")
    before = _sha(old / "study.sqlite")
    code, _, err = run_main("study", "export", str(old), "--out", str(tmp_path / "ex"))
    assert code == 0, err
    assert _sha(old / "study.sqlite") == before  # a read-only open migrates a copy in memory, not the file
    token = links(old)[0]["token"]
    with TestClient(build_app(old)) as client:
        task = client.get(f"/api/{token}/task").json()
        assert task["practice"] is True and task["world_number"] == 0
        body = {"task": task["task"], "assignment": {str(a): task["letters"][i] for i, a in enumerate(task["agents"])}}
        assert client.post(f"/api/{token}/answer", json=body, headers={"Idempotency-Key": "k1"}).status_code == 200
        assert client.get("/join/anything").status_code == 404  # an old study has no join link
    con = sqlite3.connect(old / "study.sqlite")
    try:
        assert con.execute("PRAGMA application_id").fetchone()[0] == APPLICATION_ID
        assert con.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION
        assert con.execute("SELECT answer_key FROM tasks WHERE id=?", (task["task"],)).fetchone()[0] == "k1"
        assert con.execute("SELECT value FROM meta WHERE key='schema_version'").fetchone()[0] == str(SCHEMA_VERSION)
    finally:
        con.close()


def _zero(p: Path) -> None:
    p.write_bytes(b"")


def _text(p: Path) -> None:
    p.write_text("participant,world\n" * 50)


def _foreign(p: Path) -> None:
    p.unlink()
    con = sqlite3.connect(p)
    con.execute("CREATE TABLE notes (x)")
    con.commit()
    con.close()


def _directory(p: Path) -> None:
    p.unlink()
    p.mkdir()


def _truncated(p: Path) -> None:
    data = p.read_bytes()
    p.write_bytes(data[: len(data) // 2])


def _bad_header(p: Path) -> None:
    data = bytearray(p.read_bytes())
    data[:16] = b"not sqlite here!"
    p.write_bytes(bytes(data))


def _newer(p: Path) -> None:
    con = sqlite3.connect(p)
    con.execute(f"PRAGMA user_version={SCHEMA_VERSION + 1}")
    con.close()


@pytest.mark.parametrize("damage", [_zero, _text, _foreign, _directory, _truncated, _bad_header, _newer],
                         ids=lambda f: f.__name__.strip("_"))
def test_a_damaged_store_is_one_line_and_untouched(good: Path, tmp_path: Path, damage: Callable[[Path], None]) -> None:
    study = tmp_path / "study"
    shutil.copytree(good, study)
    damage(study / "study.sqlite")
    before = _sha(study / "study.sqlite")
    for args in (["study", "export", str(study)], ["report", str(study), "--boot", "100"],
                 ["study", "withdraw", str(study), "P001"]):
        code, out, err = run_main(*args)
        assert code == 2 and err.startswith("error: ") and err.count("\n") == 1, (args, err)
        assert "Traceback" not in err and "study.sqlite" in err
        assert _sha(study / "study.sqlite") == before
    assert not (study / "export").exists() and not (study / "report.md").exists()
    assert sorted(x.name for x in study.iterdir() if x.name.startswith("study.sqlite")) == ["study.sqlite"]


def test_import_of_a_huge_field_is_one_line(good: Path, tmp_path: Path) -> None:
    study = tmp_path / "study"
    shutil.copytree(good, study)
    before = _sha(study / "study.sqlite")
    for name, field in (("huge.csv", "x" * 200_000), ("long.csv", "y" * 5_000)):
        sheet = tmp_path / name
        sheet.write_text(f"participant,world,agent,goal\nS1,w00000,1,{field}\n")
        code, _, err = run_main("study", "import", str(sheet), "--study", str(study))
        assert code == 2 and err.count("\n") == 1 and "line 2" in err, err
    assert _sha(study / "study.sqlite") == before


def test_serve_with_a_bad_host_or_a_busy_port_is_one_line(good: Path) -> None:
    busy = socket.socket()
    busy.bind(("127.0.0.1", 0))
    busy.listen(1)
    port = str(busy.getsockname()[1])
    try:
        cases = [(["--port", port], "the port is in use"),
                 (["--host", "no-such-host.invalid"], "not an address of this machine"),
                 (["--host", "0.0.0.0"], "give --public-url"),
                 (["--host", "0.0.0.0", "--public-url", "ftp://x"], "--public-url"),
                 (["--host", "127.0.0.1", "--public-url", "https://a b"], "--public-url")]
        for args, message in cases:
            code, out, err = run_main("study", "serve", str(good), *args)
            assert code == 2 and message in err and err.count("\n") == 1 and "Traceback" not in err, (args, err)
        # beyond loopback: the warning names the risks before the bind (which fails here: the port is busy)
        probe = socket.socket()
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            probe.bind(("0.0.0.0", int(port)))
            wildcard_busy = False
        except OSError:
            wildcard_busy = True
        finally:
            probe.close()
        if wildcard_busy:  # never serve on 0.0.0.0 in a test
            code, _, err = run_main("study", "serve", str(good), "--host", "0.0.0.0", "--port", port,
                                    "--public-url", "https://study.example.org")
            lines = err.splitlines()
            assert code == 2 and len(lines) == 2 and "the port is in use" in lines[1]
            assert lines[0].startswith("warning: serving beyond this machine") and "HTTPS reverse proxy" in lines[0]
    finally:
        busy.close()


def test_admin_page_gives_the_join_link_at_the_public_url(good: Path) -> None:
    from starlette.testclient import TestClient

    from goalassign.study.app import build_app

    admin = (good / "admin.txt").read_text().strip().rsplit("/", 1)[1]
    join = (good / "join.txt").read_text().strip().rsplit("/", 1)[1]
    with TestClient(build_app(good, public_url="https://study.example.org")) as client:
        page = client.get(f"/admin/{admin}").text
    assert f"https://study.example.org/join/{join}" in page


def test_output_folders_that_cannot_be_written_are_one_line(good: Path, tmp_path: Path) -> None:
    afile = tmp_path / "a-file"
    afile.write_text("x")
    for out in (afile, afile / "sub", Path("/dev/null/study"), Path("/proc/study")):
        code, _, err = run_main("study", "create", "--preset", "paper", "--count", "1", "--participants", "1",
                                "--out", str(out))
        assert code == 2 and err.count("\n") == 1 and "Traceback" not in err, (out, err)
        code, _, err = run_main("study", "export", str(good), "--out", str(out))
        assert code == 2 and err.count("\n") == 1 and "Traceback" not in err, (out, err)
    assert afile.read_text() == "x"
