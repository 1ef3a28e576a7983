"""Exceptions with one-line messages: bad input (exit code 2 in the CLI) and failed model requests (exit 1)."""

from __future__ import annotations

from pathlib import Path


class InputError(ValueError):
    """Bad user input (a file, a config, an option). ``str(err)`` is one line."""

    def __init__(self, problem: str, source: str | Path | None = None) -> None:
        self.problem = " ".join(str(problem).split())
        self.source = None if source is None else str(source)
        super().__init__(f"{self.source}: {self.problem}" if self.source else self.problem)


class RequestFailed(RuntimeError):
    """A model request failed for good (after its retries): an episode error, never a result.

    The CLI prints ``str(err)`` as one ``error:`` line and exits 1.
    """

    def __init__(self, message: str) -> None:
        super().__init__(" ".join(str(message).split()))
