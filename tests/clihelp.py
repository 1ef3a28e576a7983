"""Run the CLI in this process and capture what it printed (shared by the CLI tests)."""

from __future__ import annotations

import hashlib
from pathlib import Path

import pytest

from goalassign.cli import main


def run_main(args: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    """(exit code, stdout, stderr) of ``goalassign ARGS``; the CLI always ends in SystemExit."""
    with pytest.raises(SystemExit) as info:
        main(args)
    out, err = capsys.readouterr()
    code = info.value.code
    return (code if isinstance(code, int) else 0), out, err


def one_line_error(code: int, err: str, *needles: str) -> str:
    """Exit 2 with exactly one ``error:`` line naming each of ``needles``, no traceback; return that line."""
    assert code == 2, err[-2000:]
    assert "Traceback" not in err, err[-2000:]
    lines = [ln for ln in err.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1 and len(lines[0]) < 400, err[-2000:]
    for n in needles:
        assert n in lines[0], lines[0]
    return lines[0]


def sha(path: Path) -> str:
    """The sha256 of a file's bytes (a refused store must keep them)."""
    return hashlib.sha256(path.read_bytes()).hexdigest()


def tree_digest(folder: Path) -> str:
    """sha256 over every file's path and bytes under ``folder`` (a command that must write nothing leaves it)."""
    h = hashlib.sha256()
    for p in sorted(folder.rglob("*")):
        h.update(str(p.relative_to(folder)).encode())
        if p.is_file():
            h.update(p.read_bytes())
    return h.hexdigest()
