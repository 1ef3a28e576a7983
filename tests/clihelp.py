"""Run the CLI in this process and capture what it printed (shared by the CLI tests)."""

from __future__ import annotations

import pytest

from goalassign.cli import main


def run_main(args: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    """(exit code, stdout, stderr) of ``goalassign ARGS``; the CLI always ends in SystemExit."""
    with pytest.raises(SystemExit) as info:
        main(args)
    out, err = capsys.readouterr()
    code = info.value.code
    return (code if isinstance(code, int) else 0), out, err
