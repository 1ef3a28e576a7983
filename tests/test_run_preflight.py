"""A run's errors are decided before work (issue 21, item 6).

Every row's endpoint, files (model file, template, answer cache) and options, and every world's
events against each row's execution, are checked before ``goalassign run`` prints its plan or
opens its store for writing: the error is one line, exit 2, no traceback; a new out folder gets
no ``results.sqlite``, and an existing store keeps every byte (sha256 before and after).
"""

from __future__ import annotations

import shutil
import socket
import sqlite3
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import yaml

from clihelp import one_line_error, run_main, sha

PLAIN = "size: 6\nagents: [[0, 0], [5, 5]]\ngoals: [[0, 5], [5, 0]]\n"
MOVING = PLAIN + "events: [{t: 2, block: [3, 3]}]\n"
GREEDY = {"name": "greedy", "policy": "greedy"}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A worlds folder (one plain world, one with an event) and the files the cases point at."""
    root = tmp_path_factory.mktemp("files")
    (root / "worlds").mkdir()
    (root / "worlds" / "plain.yaml").write_text(PLAIN)
    (root / "worlds" / "moving.yaml").write_text(MOVING)
    (root / "not-gguf.bin").write_bytes(b"PK\x03\x04 a zip, not a model")
    (root / "a-folder").mkdir()
    (root / "text-file").write_text("hello\n")
    con = sqlite3.connect(root / "theirs.sqlite")
    con.execute("CREATE TABLE contacts (name TEXT)")
    con.commit()
    con.close()
    return root


def write_exp(root: Path, folder: Path, strategies: list[dict[str, Any]], **extra: Any) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    p = folder / "exp.yaml"
    data = {"worlds": {"dir": str(root / "worlds")}, "strategies": strategies, **extra}
    p.write_text(yaml.safe_dump(data, sort_keys=False))
    return p


def llm(**options: Any) -> dict[str, Any]:
    return {"name": "model", "policy": "llm", "ranking": "once", **options}


#: case -> (the strategy row after greedy, extra experiment keys, what the error line says).
CASES: dict[str, tuple[Any, dict[str, Any], str]] = {
    "endpoint-refuses": (lambda root: llm(backend="openai", model="m", base_url=f"http://127.0.0.1:{free_port()}/v1"),
                         {}, "cannot reach the endpoint"),
    "model-file-missing": (lambda root: llm(backend="llama-cpp", model_path=str(root / "none.gguf")), {},
                           "no such model file"),
    "model-file-not-gguf": (lambda root: llm(backend="llama-cpp", model_path=str(root / "not-gguf.bin")), {},
                            "not a GGUF model file"),
    "model-path-a-folder": (lambda root: llm(backend="llama-cpp", model_path=str(root / "a-folder")), {},
                            "not a file"),
    "template-missing": (lambda root: llm(backend="llama-cpp", template=str(root / "none.j2")), {},
                         "no such template"),
    "image-with-llama-cpp": (lambda root: llm(backend="llama-cpp", image=True), {}, "text-only"),
    "image-yes-with-llama-cpp": (lambda root: llm(backend="llama-cpp", image="yes"), {}, "image"),
    "cache-a-folder": (lambda root: llm(backend="llama-cpp"), {"llm_cache": "a-folder"}, "LLM answer cache"),
    "cache-a-text-file": (lambda root: llm(backend="llama-cpp"), {"llm_cache": "text-file"}, "LLM answer cache"),
    "cache-another-database": (lambda root: llm(backend="llama-cpp"), {"llm_cache": "theirs.sqlite"},
                               "LLM answer cache"),
    "cache-under-a-file": (lambda root: llm(backend="llama-cpp"), {"llm_cache": "text-file/c.sqlite"},
                           "not under a folder"),
    "events-under-static": (lambda root: {"name": "optimal", "policy": "optimal", "execution": "static"}, {},
                            "execution 'static'"),
    "events-under-mapf": (lambda root: {"name": "mapf", "policy": "greedy", "execution": "mapf"}, {},
                          "execution 'mapf'"),
}


@pytest.fixture(scope="module")
def stored(files: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A finished store of the greedy row on both worlds."""
    from goalassign.experiment import run_experiment

    out = tmp_path_factory.mktemp("stored") / "out"
    exp = write_exp(files, out.parent, [GREEDY])
    assert run_experiment(exp, out=out, workers=1, executor="inline", progress=False, log=lambda _: None).written == 2
    return out


@pytest.mark.parametrize("case", sorted(CASES))
def test_refused_before_the_plan_and_the_store(case: str, files: Path, stored: Path, tmp_path: Path,
                                               monkeypatch: pytest.MonkeyPatch,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.chdir(files)  # llm_cache paths are relative to the working folder
    monkeypatch.setenv("NO_PROXY", "127.0.0.1")
    row, extra, needle = CASES[case]
    exp = write_exp(files, tmp_path, [GREEDY, row(files)], **extra)
    # a new out folder: nothing is created
    fresh = tmp_path / "fresh"
    code, _, err = run_main(["run", str(exp), "--out", str(fresh), "--no-report", "--workers", "1"], capsys)
    one_line_error(code, err, needle)
    assert "episodes planned" not in err and not (fresh / "results.sqlite").exists()
    # an existing store: refused untouched, before the plan
    existing = tmp_path / "existing"
    shutil.copytree(stored, existing)
    before = sha(existing / "results.sqlite")
    code, _, err = run_main(["run", str(exp), "--out", str(existing), "--no-report", "--workers", "1"], capsys)
    one_line_error(code, err, needle)
    assert "episodes planned" not in err
    assert sha(existing / "results.sqlite") == before
    wal = existing / "results.sqlite-wal"
    assert not wal.exists() or wal.stat().st_size == 0


@pytest.fixture()
def hangs_up() -> Iterator[str]:
    """An endpoint that accepts each connection and closes it at once (alive for the preflight's probe,
    useless for a request): the base URL."""
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(16)
    srv.settimeout(0.2)
    stop = threading.Event()

    def serve() -> None:
        while not stop.is_set():
            try:
                conn, _ = srv.accept()
            except OSError:
                continue
            conn.close()

    t = threading.Thread(target=serve, daemon=True)
    t.start()
    yield f"http://127.0.0.1:{srv.getsockname()[1]}/v1"
    stop.set()
    t.join()
    srv.close()


def test_an_endpoint_that_fails_at_its_first_request_still_keeps_the_classical_episodes(
        hangs_up: str, files: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setenv("NO_PROXY", "127.0.0.1")
    exp = write_exp(files, tmp_path, [GREEDY, llm(backend="openai", model="m", base_url=hangs_up, max_retries=0)])
    out = tmp_path / "out"
    code, _, err = run_main(["run", str(exp), "--out", str(out), "--no-report", "--workers", "1"], capsys)
    one_line_error(code, err, "model")
    assert "episodes planned" in err  # past the preflight: the endpoint listens
    con = sqlite3.connect(out / "results.sqlite")
    assert con.execute("SELECT strategy, COUNT(*) FROM episodes GROUP BY strategy").fetchall() == [("greedy", 2)]
    con.close()
