"""Shared fixtures (keep this small: tests import what they need directly)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest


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
