"""Exceptions for bad input: one-line messages that the CLI turns into exit code 2."""

from __future__ import annotations

from pathlib import Path


class InputError(ValueError):
    """Bad user input (a file, a config, an option). ``str(err)`` is one line."""

    def __init__(self, problem: str, source: str | Path | None = None) -> None:
        self.problem = " ".join(str(problem).split())
        self.source = None if source is None else str(source)
        super().__init__(f"{self.source}: {self.problem}" if self.source else self.problem)
