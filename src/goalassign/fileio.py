"""Reading user files with one-line errors that name the file."""

from __future__ import annotations

import json
import os
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import yaml

from .errors import InputError


def read_text(path: str | Path, error: type[InputError] = InputError) -> str:
    """The file's UTF-8 text; a missing, unreadable or directory path raises ``error``."""
    p = Path(path)
    try:
        return p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise error("no such file", p) from None
    except IsADirectoryError:
        raise error("is a directory, not a file", p) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise error(f"cannot read: {exc}", p) from None


def read_data(path: str | Path, error: type[InputError] = InputError) -> Any:
    """Parsed YAML (or JSON, by a ``.json`` suffix); a syntax error raises ``error`` with its line."""
    p = Path(path)
    text = read_text(p, error)
    try:
        return json.loads(text) if p.suffix.lower() == ".json" else yaml.safe_load(text)
    except json.JSONDecodeError as exc:
        raise error(f"invalid JSON at line {exc.lineno}: {exc.msg}", p) from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        raise error(f"invalid YAML{where}", p) from None


@contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """A temporary path beside ``path`` to write to; renamed over ``path`` only on success.

    The temporary name is unique per process and thread and keeps the suffix (writers
    that choose a format by it still work); on an exception it is removed, so a reader
    never sees a half-written file.
    """
    p = Path(path)
    tmp = p.with_name(f".{p.stem}.{os.getpid()}.{threading.get_ident()}.tmp{p.suffix}")
    try:
        yield tmp
        tmp.replace(p)
    finally:
        tmp.unlink(missing_ok=True)


def write_atomic(path: str | Path, data: bytes | str) -> Path:
    """Write ``data`` (text as UTF-8) to ``path`` atomically."""
    with atomic_path(path) as tmp:
        if isinstance(data, str):
            tmp.write_text(data, encoding="utf-8")
        else:
            tmp.write_bytes(data)
    return Path(path)
