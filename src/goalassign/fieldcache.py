"""BFS distance fields on demand, in a cache whose memory is bounded in bytes: distances that fit big maps.

A one-shot world holds one dense field per goal (:class:`goalassign.distance.Distances`).
A lifelong problem cannot: the warehouse problem has 15,381 distinct errand
cells on a 500 x 500 grid, which as dense ``int32`` fields would be 15 GB, and
a map with 2 million free cells and 10,000 targets would be 80 GB. What a step
needs is the fields of the targets agents are heading for now (at most one per
agent) and, for scheduling, the distances between a few cells. So
:class:`FieldCache`:

* computes a field when it is first asked for, with :mod:`goalassign.distance`'s
  compiled BFS kernel (:func:`~goalassign.distance.distance_fields`), several
  missing ones in one threaded call (:meth:`FieldCache.rows`);
* keeps fields in least-recently-used order and evicts the oldest when the next
  one would pass the limit, which is counted in bytes (:attr:`FieldCache.limit_bytes`,
  shown by :meth:`FieldCache.describe` with the bytes held, hits, misses and
  evictions), in the rows of one array that a compiled kernel indexes directly
  (:meth:`FieldCache.rows`: a step asks for the fields of all targets at once, and
  they stay put until the next call);
* stores each field only over the bounding box of the grid's free cells, in the
  smallest integer type that holds its distances
  (:func:`~goalassign.distance.field_dtype`): the warehouse map is 140 rows of a
  500 x 500 square, so a field is 140 x 500 ``int16`` = 140 kB instead of 1 MB
  (``int32``, whole square).

Distances are symmetric on the 4-connected grid, so the field of a target gives
the distance from every cell to it (and a field is keyed by its source cell).

:meth:`FieldCache.lower_bound` is the heuristic for when no field should be
computed (pruning candidate tasks before exact costs): the Manhattan distance,
``|dr| + |dc|``, a true lower bound of the BFS distance (exact with no
obstacles), O(1) per pair and no memory. It is ``UNREACHABLE``-blind: a pair in
different components gets a finite bound; only a field says -1.
"""

from __future__ import annotations

import time

import numpy as np

from .distance import UNREACHABLE, distance_fields, field_dtype

#: Default cache limit: 256 MiB of fields.
DEFAULT_LIMIT_BYTES = 256 * 2**20


class CacheTooSmall(ValueError):
    """More distinct fields were asked for at once than the cache's limit holds (one line, naming the limit)."""


def human_bytes(n: int) -> str:
    """``n`` bytes in B, KiB, MiB or GiB (one decimal above bytes)."""
    for unit, scale in (("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if n >= scale:
            return f"{n / scale:.1f} {unit}"
    return f"{n} B"


class FieldCache:
    """BFS fields of source cells of one grid, computed on demand, LRU within ``limit_bytes``.

    ``obstacles``: the ``(N, N)`` bool grid; ``limit_bytes``: most bytes of fields held (at
    least one field is always held, whatever the limit). The fields live in the rows of one
    ``(capacity, h * w)`` array, :attr:`slab` (allocated once; the operating system backs only
    the rows written), so a compiled kernel reads any cached field by its row
    (:meth:`rows`) without a copy.
    """

    def __init__(self, obstacles: np.ndarray, limit_bytes: int = DEFAULT_LIMIT_BYTES) -> None:
        blocked = np.asarray(obstacles, dtype=bool)
        if limit_bytes < 1:
            raise ValueError("limit_bytes must be positive")
        free = np.argwhere(~blocked)
        if free.size:
            (r0, c0), (r1, c1) = free.min(axis=0), free.max(axis=0)
        else:
            r0 = c0 = r1 = c1 = 0
        #: ``(row0, col0)`` of the stored box, and its shape: fields cover ``[row0:row0+h, col0:col0+w]``.
        self.origin = (int(r0), int(c0))
        self.box = blocked[r0 : r1 + 1, c0 : c1 + 1]
        self.shape = self.box.shape
        self.dtype = field_dtype(self.box)
        self.field_bytes = int(self.box.size * self.dtype.itemsize)
        self.limit_bytes = int(limit_bytes)
        self.size = blocked.shape[0]
        #: Most fields held at once: what the limit holds (at least 1), and never more than there are free cells.
        self.capacity = max(1, min(self.limit_bytes // self.field_bytes, int((~self.box).sum())))
        self.slab = np.empty((self.capacity, self.box.size), dtype=self.dtype)
        # LRU by stamps: the slab row of each box cell's field (-1: none), the cell of each row (-1: spare),
        # and when each row was last asked for (0: never).
        self._row_of = np.full(self.box.size, -1, dtype=np.int64)
        self._key_of = np.full(self.capacity, -1, dtype=np.int64)
        self._used = np.zeros(self.capacity, dtype=np.int64)
        self._clock = 0
        self._filled = 0  # rows 0 .. _filled-1 have held a field
        self._free_key = ~self.box.ravel()
        self.hits = 0
        self.misses = 0
        self.evictions = 0
        #: Seconds spent computing fields (BFS), over all misses.
        self.bfs_s = 0.0

    @property
    def bytes(self) -> int:
        """Bytes of the fields held now."""
        return len(self) * self.field_bytes

    def __len__(self) -> int:
        return int((self._key_of >= 0).sum())

    def __contains__(self, cell: tuple[int, int]) -> bool:
        return bool(self._row_of[self._keys(np.asarray([cell]))[0]] >= 0)

    def local(self, cells: np.ndarray) -> np.ndarray:
        """Flat indices of ``(m, 2)`` grid cells in the stored box (the column of a :attr:`slab` row)."""
        rc = np.asarray(cells, dtype=np.int64).reshape(-1, 2)
        return (rc[:, 0] - self.origin[0]) * self.shape[1] + (rc[:, 1] - self.origin[1])

    def _keys(self, cells: np.ndarray) -> np.ndarray:
        """:meth:`local` of cells that must be free cells of the box (the first other one raises ValueError)."""
        rc = np.asarray(cells, dtype=np.int64).reshape(-1, 2)
        r, c = rc[:, 0] - self.origin[0], rc[:, 1] - self.origin[1]
        ok = (r >= 0) & (r < self.shape[0]) & (c >= 0) & (c < self.shape[1])
        keys = np.where(ok, r * self.shape[1] + c, 0)
        ok &= self._free_key[keys]
        if not ok.all():
            bad = rc[int(np.flatnonzero(~ok)[0])].tolist()
            raise ValueError(f"cell {bad} is not a free cell of the grid")
        return keys

    def rows(self, cells: np.ndarray) -> np.ndarray:
        """The :attr:`slab` row of each of ``(m, 2)`` cells' fields, the missing ones computed in one threaded
        BFS call; every returned row stays valid until the next call.

        Raises :class:`CacheTooSmall` (a ValueError) when the cells have more distinct fields than
        :attr:`capacity`.
        """
        keys = self._keys(cells)
        wanted = np.unique(keys)
        if wanted.size > self.capacity:
            raise CacheTooSmall(f"{wanted.size} distinct fields asked for at once; the cache holds "
                             f"{self.capacity} ({human_bytes(self.limit_bytes)}): raise its limit")
        self._clock += 1
        have = self._row_of[wanted]
        self._used[have[have >= 0]] = self._clock  # the ones asked for are the most recent: never evicted below
        missing = wanted[have < 0]
        self.misses += int(missing.size)
        self.hits += int(keys.size - missing.size)
        if missing.size:
            take = self._free_rows(missing.size)
            old = self._key_of[take]
            self.evictions += int((old >= 0).sum())
            self._row_of[old[old >= 0]] = -1
            src = np.stack(np.divmod(missing, self.shape[1]), axis=1)
            t0 = time.perf_counter()
            self.slab[take] = distance_fields(self.box, src, self.dtype).reshape(missing.size, -1)
            self.bfs_s += time.perf_counter() - t0
            self._key_of[take] = missing
            self._row_of[missing] = take
            self._used[take] = self._clock
        return self._row_of[keys]

    def _free_rows(self, k: int) -> np.ndarray:
        """``k`` rows to fill: never-used rows first (in order), then the least recently used ones."""
        fresh = np.arange(self._filled, min(self.capacity, self._filled + k), dtype=np.int64)
        self._filled += fresh.size
        if fresh.size == k:
            return fresh
        rest = k - fresh.size
        used = self._used.copy()
        used[fresh] = self._clock  # not the rows just taken
        return np.concatenate([fresh, np.argpartition(used, rest - 1)[:rest]])

    def field(self, cell: tuple[int, int] | np.ndarray) -> np.ndarray:
        """The ``shape`` field of BFS distances from ``cell`` (a free cell), -1 where unreachable (a copy)."""
        return self.fields(np.asarray([cell]))[0]

    def fields(self, cells: np.ndarray) -> list[np.ndarray]:
        """The fields of ``(m, 2)`` cells, in order (copies, see :meth:`rows`)."""
        return [self.slab[r].reshape(self.shape).copy() for r in self.rows(cells).tolist()]

    def distance(self, a: tuple[int, int] | np.ndarray, b: tuple[int, int] | np.ndarray) -> int:
        """BFS distance between free cells ``a`` and ``b`` (-1 when unreachable), from ``b``'s field."""
        f = self.field(b)
        return int(f.ravel()[self.local(np.asarray([a]))[0]])

    @staticmethod
    def lower_bound(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Manhattan distance between ``(..., 2)`` cell arrays: a lower bound of the BFS distance (module docstring)."""
        d = np.abs(np.asarray(a, dtype=np.int64) - np.asarray(b, dtype=np.int64))
        return np.asarray(d[..., 0] + d[..., 1])

    def describe(self) -> str:
        """One line: fields held, bytes held of the limit (and in bytes), field size, hits, misses (the fields
        computed), evictions. No times (the same episode gives the same line); :attr:`bfs_s` has them."""
        return (f"field cache: {len(self)} fields, {human_bytes(self.bytes)} of {human_bytes(self.limit_bytes)} "
                f"(limit {self.limit_bytes:,} bytes; {self.shape[0]}x{self.shape[1]} {self.dtype.name}, "
                f"{human_bytes(self.field_bytes)} a field), {self.hits} hits, {self.misses} misses, "
                f"{self.evictions} evictions")


__all__ = ["DEFAULT_LIMIT_BYTES", "UNREACHABLE", "CacheTooSmall", "FieldCache", "human_bytes"]
