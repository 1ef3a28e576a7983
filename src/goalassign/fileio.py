"""Reading user files with hard limits and one-line errors that name the file; atomic writes.

Every user file (scenario, experiment, pricing, template, MovingAI map) is read by
:func:`read_text` or :func:`read_data`, which refuse, with one short line each:

* anything but a regular file (a FIFO, ``/dev/zero``, a directory): opened without
  blocking and checked with ``fstat`` before a byte is read;
* a file larger than :data:`MAX_DATA_BYTES` (YAML/JSON) or :data:`MAX_TEXT_BYTES` (other
  text), checked before reading; ``GOALASSIGN_MAX_FILE_MB`` raises both for a huge world;
* nesting deeper than :data:`MAX_DEPTH` (checked before the parser sees the text: libyaml
  recurses in C and would crash, the JSON decoder raises ``RecursionError``);
* an integer (or float) literal longer than :data:`MAX_NUMBER_CHARS` characters;
* YAML aliases that expand to more than :data:`MAX_ALIAS_NODES` nodes (an "alias bomb");
* a duplicate key in a mapping (YAML or JSON): the last one would silently win; also two
  keys that differ in YAML but are equal in Python (``1``, ``1.0`` and ``true``);
* YAML tags other than the plain scalar ones (``!!binary``, ``!!set``, ``!!python/...``).

YAML is read from libyaml's event stream (``yaml.CSafeLoader`` when PyYAML has libyaml,
else the pure-Python parser) and built into Python objects here, without libyaml's
recursive composer: the same values as ``yaml.safe_load`` (merge keys ``<<`` included),
about eight times faster on large flow-style files. Messages quote values through
:func:`short`, so no error is longer than one short line.
"""

from __future__ import annotations

import json
import os
import re
import stat
import threading
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from pathlib import Path
from typing import Any

import yaml

from .errors import InputError

#: Largest YAML or JSON file read (bytes): a world of 1,200,000 obstacle cells, which loads in
#: 6-11 s (YAML) or 2-4 s (JSON) and 290 MB on the shared 2-core development machine. Larger: MAX_FILE_MB_ENV.
MAX_DATA_BYTES = 16 * 1024 * 1024
#: Largest other text file read (MovingAI maps and scenarios, prompt templates).
MAX_TEXT_BYTES = 64 * 1024 * 1024
#: Environment variable that, in MiB, replaces both size limits (for a user with a huge world).
MAX_FILE_MB_ENV = "GOALASSIGN_MAX_FILE_MB"
#: Deepest nesting of lists and mappings accepted (a scenario needs 3, an experiment file 5).
MAX_DEPTH = 64
#: Longest integer or float literal, in characters (Python refuses ints of over 4,300 digits).
MAX_NUMBER_CHARS = 100
#: Most nodes that YAML aliases (``*name``) may add by repeating their anchors' contents.
MAX_ALIAS_NODES = 100_000
#: Longest quoted value inside an error message.
MAX_QUOTE_CHARS = 60


class LimitError(InputError):
    """A file exceeds one of this module's limits."""


def clip(text: str, limit: int = MAX_QUOTE_CHARS) -> str:
    """``text`` on one line, cut to ``limit`` characters (ending in ``...`` when cut)."""
    text = " ".join(str(text).split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


def short(value: Any, limit: int = MAX_QUOTE_CHARS) -> str:
    """``repr(value)`` on one line, cut to ``limit`` characters, for messages."""
    return clip(_REPR.repr(value), limit)  # reprlib: never builds the repr of a huge or deep value


def _short_repr() -> Any:
    import reprlib

    r = reprlib.Repr()
    r.maxlevel, r.maxlist, r.maxtuple, r.maxdict, r.maxset = 3, 6, 6, 4, 4
    r.maxstring = r.maxother = r.maxlong = MAX_QUOTE_CHARS
    return r


_REPR = _short_repr()


def _size_limit(default: int) -> int:
    raw = os.environ.get(MAX_FILE_MB_ENV)
    if not raw:
        return default
    try:
        mb = float(raw)
    except ValueError:
        raise InputError(f"{MAX_FILE_MB_ENV} must be a number of MiB, got {short(raw)}") from None
    if not mb > 0:
        raise InputError(f"{MAX_FILE_MB_ENV} must be positive, got {short(raw)}")
    return int(mb * 1024 * 1024)


def read_bytes(path: str | Path, error: type[InputError] = InputError, *, limit: int = MAX_TEXT_BYTES) -> bytes:
    """The bytes of a regular file of at most ``limit`` bytes; anything else raises ``error``."""
    p = Path(path)
    try:
        fd = os.open(p, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0))
    except FileNotFoundError:
        raise error("no such file", p) from None
    except IsADirectoryError:
        raise error("is a directory, not a file", p) from None
    except OSError as exc:
        raise error(f"cannot read: {exc.strerror or exc}", p) from None
    try:
        st = os.fstat(fd)
        if stat.S_ISDIR(st.st_mode):
            raise error("is a directory, not a file", p)
        if not stat.S_ISREG(st.st_mode):
            kind = ("a FIFO" if stat.S_ISFIFO(st.st_mode) else "a device" if stat.S_ISCHR(st.st_mode)
                    or stat.S_ISBLK(st.st_mode) else "a socket" if stat.S_ISSOCK(st.st_mode) else "special")
            raise error(f"not a regular file ({kind})", p)
        if st.st_size > limit:
            raise LimitError(f"file is {_mib(st.st_size)}, over the limit of {_mib(limit)} "
                             f"(set {MAX_FILE_MB_ENV} to raise it)", p)
        chunks: list[bytes] = []
        total = 0
        while True:
            chunk = os.read(fd, min(1 << 20, limit + 1 - total))
            if not chunk:
                break
            chunks.append(chunk)
            total += len(chunk)
            if total > limit:
                raise LimitError(f"file grew over the limit of {_mib(limit)} while being read", p)
        return b"".join(chunks)
    except OSError as exc:
        raise error(f"cannot read: {exc.strerror or exc}", p) from None
    finally:
        os.close(fd)


def _mib(n: int) -> str:
    return f"{n / (1024 * 1024):.1f} MiB" if n >= 1024 * 1024 else f"{n} bytes"


def read_text(path: str | Path, error: type[InputError] = InputError, *, limit: int | None = None) -> str:
    """The UTF-8 text of a regular file (see :func:`read_bytes`); any problem raises ``error``."""
    p = Path(path)
    data = read_bytes(p, error, limit=_size_limit(MAX_TEXT_BYTES) if limit is None else limit)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise error(f"cannot read: not UTF-8 text (byte {exc.start})", p) from None


def read_data(path: str | Path, error: type[InputError] = InputError) -> Any:
    """Parsed YAML (or JSON, by a ``.json`` suffix) within this module's limits; problems raise ``error``."""
    p = Path(path)
    text = read_text(p, error, limit=_size_limit(MAX_DATA_BYTES))
    return parse_data(text, json_format=p.suffix.lower() == ".json", source=p, error=error)


def parse_data(text: str, *, json_format: bool = False, source: str | Path | None = None,
               error: type[InputError] = InputError) -> Any:
    """Parse YAML (or JSON) text with the limits of :func:`read_data`."""
    try:
        return _load_json(text) if json_format else _load_yaml(text)
    except _Problem as exc:
        raise error(exc.message, source) from None
    except json.JSONDecodeError as exc:
        raise error(f"invalid JSON at line {exc.lineno}: {exc.msg}", source) from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None)
        raise error(f"invalid YAML{where}" + (f": {clip(problem, 80)}" if problem else ""), source) from None
    except RecursionError:  # only if MAX_DEPTH was raised above the interpreter's limit
        raise error(f"nested deeper than {MAX_DEPTH} levels", source) from None


class _Problem(Exception):
    def __init__(self, message: str, line: int | None = None) -> None:
        super().__init__(message)
        self.message = f"line {line + 1}: {message}" if line is not None else message


# ------------------------------------------------------------------------------ JSON

_JSON_STRING = re.compile(r'"(?:[^"\\]|\\.)*"', re.DOTALL)
_NOT_BRACKET = re.compile(r"[^\[\]{}]+")


def _json_scan(text: str) -> tuple[int, int]:
    """(deepest bracket nesting, longest run of digits) of JSON text outside its strings, at C speed."""
    import numpy as np

    bare = _JSON_STRING.sub('""', text)
    digits = max((len(m) for m in _DIGITS.findall(bare)), default=0)
    brackets = _NOT_BRACKET.sub("", bare).encode("ascii")
    if not brackets:
        return 0, digits
    b = np.frombuffer(brackets, dtype=np.uint8)
    step = (b == ord("[")).astype(np.int32) + (b == ord("{")) - (b == ord("]")) - (b == ord("}"))
    return int(np.cumsum(step, dtype=np.int32).max()), digits


_DIGITS = re.compile("[0-9]{" + str(MAX_NUMBER_CHARS + 1) + ",}")


def _json_pairs(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out = dict(pairs)
    if len(out) != len(pairs):
        seen: set[str] = set()
        for k, _ in pairs:
            if k in seen:
                raise _Problem(f"duplicate key {short(k)}")
            seen.add(k)
    return out


def _load_json(text: str) -> Any:
    depth, digits = _json_scan(text)
    if depth > MAX_DEPTH:
        raise _Problem(f"nested {depth} levels deep (the limit is {MAX_DEPTH})")
    if digits > MAX_NUMBER_CHARS:
        raise _Problem(f"a number of {digits} or more characters (the limit is {MAX_NUMBER_CHARS})")
    return json.loads(text, object_pairs_hook=_json_pairs)


# ------------------------------------------------------------------------------ YAML

_Loader: Any = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
_T = "tag:yaml.org,2002:"
_SCALAR_TAGS = frozenset(_T + t for t in ("str", "int", "float", "bool", "null", "timestamp", "merge", "value"))
_SEQ_TAG, _MAP_TAG = _T + "seq", _T + "map"
_PLAIN_INT = re.compile(r"[-+]?(?:0|[1-9][0-9]*)\Z")


class _Frame:
    """An open sequence or mapping while its events are read."""

    __slots__ = ("anchor", "is_map", "items", "key_lines", "line", "nodes")

    def __init__(self, is_map: bool, anchor: str | None, line: int) -> None:
        self.is_map = is_map
        self.anchor = anchor
        self.line = line
        self.items: list[Any] = []  # values, or alternating keys and values
        self.key_lines: list[int] = []  # mappings: the line of each key
        self.nodes = 1  # this collection plus everything in it, aliases expanded


def _load_yaml(text: str) -> Any:
    loader = _Loader(text)
    try:
        return _build(loader)
    finally:
        loader.dispose()


class _Builder:
    """The state of :func:`_build`: anchors, the open collections and the alias budget."""

    __slots__ = ("alias_nodes", "anchors", "result", "stack", "top")

    def __init__(self) -> None:
        self.anchors: dict[str, tuple[Any, int]] = {}
        self.stack: list[_Frame] = []
        self.top: _Frame | None = None  # stack[-1]
        self.alias_nodes = 0
        self.result: Any = None

    def add(self, value: Any, nodes: int, line: int | None) -> None:
        """Put a finished value into the open collection (or make it the document)."""
        top = self.top
        if top is not None:
            if top.is_map and not len(top.items) % 2:
                top.key_lines.append(line or 0)
            top.items.append(value)
            top.nodes += nodes
        else:
            self.result = value

    def scalar(self, loader: Any, ev: Any) -> None:
        line = ev.start_mark.line if ev.start_mark is not None else None
        value = _scalar(loader, ev, line)
        if ev.anchor is not None:
            self.anchors[ev.anchor] = (value, 1)
        self.add(value, 1, line)

    def start(self, ev: Any, is_map: bool) -> None:
        line = ev.start_mark.line if ev.start_mark is not None else None
        if ev.tag not in (None, "!", _MAP_TAG if is_map else _SEQ_TAG):
            raise _Problem(f"unsupported YAML tag {short(ev.tag)}", line)
        if len(self.stack) >= MAX_DEPTH:
            raise _Problem(f"nested deeper than {MAX_DEPTH} levels", line)
        self.top = _Frame(is_map, ev.anchor, line or 0)
        self.stack.append(self.top)

    def end(self) -> None:
        frame = self.stack.pop()
        self.top = self.stack[-1] if self.stack else None
        value = _mapping(frame) if frame.is_map else frame.items
        if frame.anchor is not None:
            self.anchors[frame.anchor] = (value, frame.nodes)
        self.add(value, frame.nodes, frame.line)

    def alias(self, ev: Any) -> None:
        line = ev.start_mark.line if ev.start_mark is not None else None
        if ev.anchor not in self.anchors:
            raise _Problem(f"undefined (or recursive) alias {short('*' + str(ev.anchor))}", line)
        value, nodes = self.anchors[ev.anchor]
        self.alias_nodes += nodes
        if self.alias_nodes > MAX_ALIAS_NODES:
            raise _Problem(f"aliases expand to over {MAX_ALIAS_NODES} nodes (an alias bomb?)", line)
        self.add(value, nodes, line)


def _build(loader: Any) -> Any:
    """Python objects from the loader's event stream: one document, within the limits."""
    b = _Builder()
    documents = 0
    get = loader.get_event
    plain_int = _PLAIN_INT.match
    scalar_event, alias_event, map_start = yaml.ScalarEvent, yaml.AliasEvent, yaml.MappingStartEvent
    starts = (yaml.SequenceStartEvent, map_start)
    ends = (yaml.SequenceEndEvent, yaml.MappingEndEvent)
    while True:
        ev = get()
        kind = type(ev)
        if kind is scalar_event:
            top = b.top
            value = ev.value
            # The bulk of a big world: a plain decimal integer inside a list.
            if (top is not None and not top.is_map and ev.tag is None and ev.anchor is None and ev.implicit[0]
                    and len(value) <= MAX_NUMBER_CHARS and plain_int(value)):
                top.items.append(int(value))
                top.nodes += 1
                continue
            b.scalar(loader, ev)
        elif kind in starts:
            b.start(ev, kind is map_start)
        elif kind in ends:
            b.end()
        elif kind is alias_event:
            b.alias(ev)
        elif kind is yaml.DocumentStartEvent:
            documents += 1
            if documents > 1:
                raise _Problem("expected one YAML document, found more", ev.start_mark.line)
        elif kind is yaml.StreamEndEvent or ev is None:
            return b.result


_MERGE = object()


def _scalar(loader: Any, ev: Any, line: int | None) -> Any:
    tag = ev.tag
    value = ev.value
    if tag is None or tag == "!":
        if ev.implicit[0] and _PLAIN_INT.match(value) and len(value) <= MAX_NUMBER_CHARS:
            return int(value)  # the common case, without the resolver's regexes
        tag = loader.resolve(yaml.ScalarNode, value, ev.implicit)
    if tag not in _SCALAR_TAGS:
        raise _Problem(f"unsupported YAML tag {short(tag)}", line)
    if tag == _T + "merge":
        return _MERGE
    if tag in (_T + "int", _T + "float") and len(value) > MAX_NUMBER_CHARS:
        raise _Problem(f"a number of {len(value)} characters (the limit is {MAX_NUMBER_CHARS})", line)
    if tag in (_T + "str", _T + "value"):
        return value
    node = yaml.ScalarNode(tag, value, ev.start_mark, ev.end_mark, ev.style)
    try:
        return loader.yaml_constructors[tag](loader, node)
    except (ValueError, OverflowError) as exc:  # e.g. timestamp 2020-13-45
        raise _Problem(f"bad {tag.removeprefix(_T)} {short(value)}: {clip(str(exc))}", line) from None


def _duplicate(out: dict[Any, Any], key: Any) -> str:
    """Why ``key`` cannot join ``out``: written twice, or equal to another key once loaded (``1``, ``1.0``
    and ``true`` are three YAML keys but one Python key, so one value would silently replace another)."""
    first = next(k for k in out if k == key)
    if type(first) is type(key):
        return f"duplicate key {short(key)}"
    return (f"keys {short(first)} and {short(key)} are the same key once loaded ({short(first)} == {short(key)} "
            "in Python): quote them to keep both as text")


def _mapping(frame: _Frame) -> dict[Any, Any]:
    items = frame.items
    out: dict[Any, Any] = {}
    merged: dict[Any, Any] = {}
    for i in range(0, len(items), 2):
        key, value = items[i], items[i + 1]
        if key is _MERGE:
            sources = value if isinstance(value, list) else [value]
            for src in reversed(sources):  # the first mapping listed wins, as in yaml.safe_load
                if not isinstance(src, dict):
                    raise _Problem("a merge key '<<' needs a mapping or a list of mappings", frame.line)
                merged.update(src)
            continue
        try:
            hash(key)
        except TypeError:
            raise _Problem(f"a mapping key must be a scalar, got {short(key)}", frame.key_lines[i // 2]) from None
        if key in out:
            raise _Problem(_duplicate(out, key), frame.key_lines[i // 2])
        out[key] = value
    if merged:
        out = {**merged, **out}
    return out


# ------------------------------------------------------------------------------ writing


@contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """A temporary path beside ``path`` to write to; renamed over ``path`` only on success.

    The temporary name is unique per process and thread and keeps the suffix (writers
    that choose a format by it still work); on an exception it is removed, so a reader
    never sees a half-written file. A full disk, a read-only file system or a missing
    folder raises :class:`InputError` (one line naming ``path``), and so does a ``path``
    that exists and is not a regular file: a device such as ``/dev/null`` is never replaced.
    """
    if not str(path).strip() or not Path(path).name:
        raise InputError(f"the path is empty or names no file: {short(str(path))}")
    p = Path(path)
    with suppress(FileNotFoundError):
        st = os.stat(p)
        if not stat.S_ISREG(st.st_mode):  # never rename over a device, a FIFO or a folder
            _check_existing(p, st, folder=False)
    tmp = p.with_name(f".{p.stem}.{os.getpid()}.{threading.get_ident()}.tmp{p.suffix}")
    try:
        yield tmp
        tmp.replace(p)
    except OSError as exc:
        raise write_error(exc, p) from None
    finally:
        with suppress(OSError):
            tmp.unlink(missing_ok=True)


def write_error(exc: OSError, path: str | Path) -> InputError:
    """One-line :class:`InputError` for a failed write (disk full, read-only, no folder)."""
    import errno

    why = {errno.ENOSPC: "no space left on the device", errno.EROFS: "read-only file system",
           errno.EDQUOT: "disk quota exceeded", errno.ENOTDIR: "a parent path is a file, not a folder",
           errno.ENOENT: "no such folder", errno.EACCES: "permission denied",
           errno.EPERM: "permission denied"}.get(exc.errno or 0, exc.strerror or type(exc).__name__)
    return InputError(f"cannot write: {why}", path)


#: Pseudo file systems that hold no user files: an output path under one is refused.
_PSEUDO_ROOTS = ("/proc", "/sys")


def check_output(path: str | Path, *, folder: bool = False, what: str = "output") -> Path:
    """``path`` checked as an output (a file, or a ``folder`` of files) before any work starts.

    Refused with one :class:`InputError` line each, and nothing created: an empty path; an existing
    path that is not a regular file or a folder (``/dev/null``, ``/dev/full``, a FIFO, a socket);
    a folder where a file is wanted and the reverse; a path under ``/proc`` or ``/sys``; a path whose
    nearest existing parent is a file, is not writable, is on a read-only file system or has no free
    space. Missing parent folders are fine: the writer creates them once the work is done. A disk
    that fills up while the file is written is :func:`atomic_path`'s one line (no half-written file).
    ``what`` names the option in messages (``--out``).
    """
    if not str(path).strip():
        raise InputError(f"{what}: the path is empty (give a {'folder' if folder else 'file name'})")
    p = Path(path)
    real = Path(os.path.realpath(p))
    for root in map(Path, _PSEUDO_ROOTS):
        if real == root or root in real.parents:
            raise InputError(f"cannot write under {root}: it is not a place for files", p)
    try:
        st = os.stat(p)
    except FileNotFoundError:
        st = None
    except OSError as exc:
        raise write_error(exc, p) from None
    if st is not None:
        _check_existing(p, st, folder)
    parent = _nearest_existing(p if folder and st is not None else p.absolute().parent)
    _check_writable(parent, p)
    return p


def _check_existing(p: Path, st: os.stat_result, folder: bool) -> None:
    """An output path that exists must be the kind asked for (a regular file, or a folder) and writable."""
    if stat.S_ISDIR(st.st_mode):
        if not folder:
            raise InputError("is a folder, not a file", p)
    elif not stat.S_ISREG(st.st_mode):
        raise InputError(f"not a regular file or folder ({_kind(st.st_mode)}): refusing to write over it", p)
    elif folder:
        raise InputError("is a file, not a folder", p)
    elif not os.access(p, os.W_OK):
        raise InputError("cannot write: permission denied", p)


def _kind(mode: int) -> str:
    return ("a FIFO" if stat.S_ISFIFO(mode) else "a device" if stat.S_ISCHR(mode) or stat.S_ISBLK(mode)
            else "a socket" if stat.S_ISSOCK(mode) else "special")


def _nearest_existing(folder: Path) -> Path:
    """``folder`` or its nearest ancestor that exists (the one a writer's ``mkdir -p`` starts from)."""
    folder = folder.absolute()
    while not os.path.lexists(folder) and folder != folder.parent:
        folder = folder.parent
    return folder


def _check_writable(parent: Path, p: Path) -> None:
    """``parent`` (the nearest existing folder above ``p``) must be a writable folder with free space
    (the file-system checks need ``os.statvfs``: POSIX)."""
    if not parent.is_dir():
        raise InputError(f"cannot write: a parent path is a file, not a folder ({clip(str(parent))})", p)
    vfs = None
    if hasattr(os, "statvfs"):
        try:
            vfs = os.statvfs(parent)
        except OSError as exc:
            raise write_error(exc, p) from None
    if vfs is not None and vfs.f_flag & os.ST_RDONLY:
        raise InputError("cannot write: read-only file system", p)
    if not os.access(parent, os.W_OK | os.X_OK):
        raise InputError("cannot write: permission denied", p)
    if vfs is not None and vfs.f_blocks > 0:
        root = getattr(os, "geteuid", lambda: -1)() == 0
        free = vfs.f_bfree if root else vfs.f_bavail  # root may use the reserved blocks
        if free == 0 or (vfs.f_files > 0 and vfs.f_ffree == 0):
            raise InputError("cannot write: no space left on the device", p)


def mkdirs(folder: str | Path) -> Path:
    """Create ``folder`` and its parents (an existing folder is fine); a failure is one :class:`InputError` line."""
    p = Path(folder)
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise write_error(exc, p) from None
    return p


def write_atomic(path: str | Path, data: bytes | str) -> Path:
    """Write ``data`` (text as UTF-8) to ``path`` atomically."""
    with atomic_path(path) as tmp:
        if isinstance(data, str):
            tmp.write_text(data, encoding="utf-8")
        else:
            tmp.write_bytes(data)
    return Path(path)
