"""The compact form of a big grid's obstacles in scenario files: ``obstacle_mask``, one string per row.

A 256x256 world with 20% obstacles lists 13,000 ``[row, col]`` cells (about
150 kB of text, the most of its loading time); as a mask it is 256 strings of
44 characters (12 kB), decoded in a millisecond::

    size: 256
    obstacle_mask: ["AAgAAAAA...", ...]   # 256 strings

``obstacle_mask[r]`` is grid row ``r`` (row 0, the bottom row, first, like every
cell in these files): the standard base64 (RFC 4648, with ``=`` padding) of the
row's ``ceil(size / 8)`` bytes, column 0 in the most significant bit of the first
byte (``numpy.packbits``), 1 for an obstacle; the unused low bits of the last byte
are 0. The mask adds to ``obstacles`` and ``obstacle_rects`` when a file has
those too (hand edits), but no cell may be listed twice.

Reading is strict: exactly ``size`` rows, each a string of exactly
:func:`row_chars` characters that is the canonical base64 of its bytes (so no
whitespace, other alphabets or stray bits), unused bits zero; the first bad row
is named in a one-line error. :func:`save_scenario <goalassign.world.save_scenario>`
writes the mask instead of cell lists when :func:`prefer_mask` says so (grids
above :data:`COMPACT_MIN_SIZE`, when the mask is the smaller text): ``generate``
and ``convert`` use it.
"""

from __future__ import annotations

import base64
import binascii
from pathlib import Path
from typing import Any

import numpy as np

from .errors import InputError
from .fileio import short

#: Grids up to this side are always written as cell lists (readable, diff-friendly).
COMPACT_MIN_SIZE = 64


def row_bytes(size: int) -> int:
    """Bytes of one packed row of a ``size``-wide grid."""
    return (size + 7) // 8


def row_chars(size: int) -> int:
    """Characters of one row's base64 string."""
    return 4 * ((row_bytes(size) + 2) // 3)


def encode_mask(mask: np.ndarray) -> list[str]:
    """The ``obstacle_mask`` strings of a ``(size, size)`` bool mask (row 0 first)."""
    packed = np.packbits(np.asarray(mask, dtype=bool), axis=1)
    return [base64.b64encode(row).decode("ascii") for row in packed]


def decode_mask(value: Any, size: int, source: str | Path | None = None,
                error: type[InputError] = InputError) -> np.ndarray:
    """The ``(size, size)`` bool mask of an ``obstacle_mask`` value; the first problem raises ``error``."""
    if not isinstance(value, list | tuple):
        raise error(f"'obstacle_mask' must be a list of {size} base64 row strings, got {type(value).__name__}",
                    source)
    if len(value) != size:
        raise error(f"'obstacle_mask' has {len(value)} rows; a {size}x{size} grid needs {size}", source)
    n_bytes, n_chars = row_bytes(size), row_chars(size)
    raw = bytearray()
    for r, row in enumerate(value):
        if not isinstance(row, str):
            raise error(f"obstacle_mask[{r}] must be a base64 string, got {type(row).__name__}", source)
        if len(row) != n_chars:
            raise error(f"obstacle_mask[{r}] has {len(row)} characters; a row of {size} cells needs {n_chars} "
                        f"(the base64 of {n_bytes} bytes)", source)
        try:
            data = base64.b64decode(row, validate=True)
        except (binascii.Error, ValueError):
            data = b""
        if len(data) != n_bytes or base64.b64encode(data).decode("ascii") != row:
            raise error(f"obstacle_mask[{r}] is not the standard base64 of {n_bytes} bytes: {short(row)}", source)
        raw += data
    packed = np.frombuffer(bytes(raw), dtype=np.uint8).reshape(size, n_bytes)
    spare = 8 * n_bytes - size
    if spare:
        stray = np.flatnonzero(packed[:, -1] & ((1 << spare) - 1))
        if stray.size:
            r = int(stray[0])
            raise error(f"obstacle_mask[{r}] sets bits past column {size - 1} (the unused low bits of its last "
                        "byte must be 0)", source)
    return np.unpackbits(packed, axis=1, count=size).astype(bool)


def prefer_mask(size: int, n_cells: int) -> bool:
    """Whether a file of a ``size`` grid with ``n_cells`` listed obstacle cells is smaller as a mask."""
    if size <= COMPACT_MIN_SIZE:
        return False
    cell_chars = n_cells * (2 * len(str(size - 1)) + 6)  # "[row, col], "
    return size * (row_chars(size) + 4) < cell_chars  # '"...", ' per row
