"""Shared fixtures (keep this small: tests import what they need directly)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest


@pytest.fixture(autouse=True)
def _no_proxy(monkeypatch: pytest.MonkeyPatch) -> None:
    """Model servers in tests listen on loopback: a proxy from the environment must never carry those calls."""
    monkeypatch.setenv("NO_PROXY", "127.0.0.1,localhost")
    monkeypatch.setenv("no_proxy", "127.0.0.1,localhost")


@pytest.fixture
def write_file(tmp_path: Path) -> Callable[[str, str], Path]:
    """``write_file(name, text)``: a file with that text in a fresh temporary folder."""

    def write(name: str, text: str) -> Path:
        path = tmp_path / name
        path.write_text(text, encoding="utf-8")
        return path

    return write


@pytest.fixture
def world_file(write_file: Callable[[str, str], Path]) -> Path:
    """A small valid scenario (the reference YAML format): 2 agents, 2 goals, 2 obstacles."""
    return write_file(
        "world.yaml",
        "size: 5\nagents: [[3, 1], [3, 4]]\ngoals: [[1, 4], [0, 0]]\nobstacles: [[3, 3], [2, 2]]\n",
    )
