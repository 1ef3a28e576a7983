"""Exceptions with one-line messages: bad input (exit code 2 in the CLI) and failed model requests (exit 1).

:func:`one_line` is the one place a message is made one line: whitespace runs (newlines
included) become one space and any other control character is written as an escape, so
a file name with a newline or an escape sequence in it cannot split or repaint the
``error:`` line. The file name an :class:`InputError` names is escaped (:func:`escape`),
not collapsed: ``a\\nb.yaml`` stays recognisable as the file it is.
"""

from __future__ import annotations

from pathlib import Path


def escape(text: str) -> str:
    """``text`` with every character that is not printable (newline, tab, ESC, U+2028, ...) written as
    its Python escape (``\\n``, ``\\t``, ``\\x1b``, ``\\u2028``); a space stays a space."""
    if text.isprintable():
        return text
    return "".join(ch if ch.isprintable() else ch.encode("unicode_escape").decode("ascii") for ch in text)


def one_line(text: str) -> str:
    """``text`` as one line: whitespace runs become one space, other control characters are escaped."""
    return escape(" ".join(str(text).split()))


class InputError(ValueError):
    """Bad user input (a file, a config, an option). ``str(err)`` is one line."""

    def __init__(self, problem: str, source: str | Path | None = None) -> None:
        self.problem = one_line(problem)
        self.source = None if source is None else escape(str(source))
        super().__init__(f"{self.source}: {self.problem}" if self.source else self.problem)


class RequestFailed(RuntimeError):
    """A model request failed for good (after its retries): an episode error, never a result.

    The CLI prints ``str(err)`` as one ``error:`` line and exits 1.
    """

    def __init__(self, message: str) -> None:
        super().__init__(one_line(message))
