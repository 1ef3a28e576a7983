"""The field cache: fields equal distance.py's, the limit in bytes holds, LRU order, the cropped box, the bound."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from clihelp import one_line_error, run_main
from goalassign.distance import distance_fields
from goalassign.fieldcache import CacheTooSmall, FieldCache
from goalassign.generate import generate_one, get_preset
from goalassign.lorr import load_lorr

WAREHOUSE = Path(__file__).parents[1] / "benchmarks" / "data" / "lorr" / "warehouse.domain" / "fulfill-example_2500.json"


def test_fields_equal_full_bfs_and_the_limit_holds() -> None:
    sc, _ = generate_one(get_preset("dense"), 0, 3)
    free = np.argwhere(~sc.obstacles)
    one = FieldCache(sc.obstacles)
    limit = 5 * one.field_bytes + one.field_bytes // 2  # room for 5 fields
    cache = FieldCache(sc.obstacles, limit_bytes=limit)
    assert cache.capacity == 5
    rng = np.random.default_rng(0)
    for cell in free[rng.integers(0, len(free), size=60)]:
        f = cache.field(cell)
        full = distance_fields(sc.obstacles, cell[None, :])[0]
        r0, c0 = cache.origin
        h, w = cache.shape
        assert np.array_equal(f, full[r0 : r0 + h, c0 : c0 + w])
        assert cache.bytes <= cache.limit_bytes and len(cache) <= 5
    assert cache.misses + cache.hits == 60 and cache.evictions == cache.misses - len(cache)
    text = cache.describe()
    assert limit == 2200 and text.startswith(
        "field cache: 5 fields, 2.0 KiB of 2.1 KiB (limit 2,200 bytes; 20x20 int8, 400 B a field)")
    assert "60 misses, 55 evictions" in text and cache.bfs_s > 0
    assert f"{cache.evictions} evictions" in text


def test_least_recently_used_is_evicted() -> None:
    blocked = np.zeros((6, 6), dtype=bool)
    cache = FieldCache(blocked, limit_bytes=2 * FieldCache(blocked).field_bytes)
    a, b, c = (0, 0), (5, 5), (2, 3)
    cache.field(a)
    cache.field(b)
    cache.field(a)  # a is now the most recent
    cache.field(c)  # so b goes
    assert a in cache and c in cache and b not in cache
    assert (cache.hits, cache.misses, cache.evictions) == (1, 3, 1)
    assert cache.distance((0, 5), a) == 5 and cache.distance(a, (0, 5)) == 5


def test_rows_stay_put_and_too_many_at_once_is_refused() -> None:
    blocked = np.zeros((8, 8), dtype=bool)
    cache = FieldCache(blocked, limit_bytes=3 * FieldCache(blocked).field_bytes)
    rows = cache.rows(np.array([[0, 0], [7, 7], [0, 0]]))
    assert rows[0] == rows[2] and rows[0] != rows[1]
    assert int(cache.slab[rows[1], 7 * 8 + 7]) == 0 and int(cache.slab[rows[0], 7 * 8 + 7]) == 14
    again = cache.rows(np.array([[7, 7], [3, 3], [4, 4]]))  # (0, 0) is the oldest: its row is reused
    assert again[0] == rows[1] and (0, 0) not in cache and set(again.tolist()) == {0, 1, 2}
    with pytest.raises(CacheTooSmall, match="4 distinct fields asked for at once; the cache holds 3"):
        cache.rows(np.array([[0, 0], [1, 1], [2, 2], [3, 3]]))
    out = cache.fields(np.array([[5, 5], [6, 6]]))
    assert all(f.base is None for f in out)  # copies: a later call cannot change them


def test_warehouse_fields_cover_only_the_map() -> None:
    sc = load_lorr(WAREHOUSE)
    cache = FieldCache(sc.obstacles)
    assert cache.origin == (0, 0) and cache.shape == (140, 500)  # the padding rows are not stored
    assert cache.dtype == np.int16 and cache.field_bytes == 140 * 500 * 2
    f = cache.field(sc.agents[0])
    assert f.shape == (140, 500) and int(f[tuple(sc.agents[0])]) == 0
    far = cache.field(sc.agents[1])
    lb = FieldCache.lower_bound(sc.agents[:1], sc.agents[1:2])[0]
    assert 0 < lb <= int(far[tuple(sc.agents[0])])
    assert "of 256.0 MiB (limit 268,435,456 bytes; 140x500 int16, 136.7 KiB a field)" in cache.describe()


def test_lower_bound_is_a_lower_bound() -> None:
    sc, _ = generate_one(get_preset("dense"), 0, 1)
    cache = FieldCache(sc.obstacles)
    free = np.argwhere(~sc.obstacles)
    f = cache.field(free[0])
    d = f[free[:, 0], free[:, 1]]
    lb = FieldCache.lower_bound(free, free[0])
    ok = d >= 0
    assert (lb[ok] <= d[ok]).all() and (lb[ok] == d[ok]).any()


def test_bad_cells_and_limits() -> None:
    blocked = np.zeros((4, 4), dtype=bool)
    blocked[1, 1] = True
    cache = FieldCache(blocked)
    with pytest.raises(ValueError, match="not a free cell"):
        cache.field((1, 1))
    with pytest.raises(ValueError, match="not a free cell"):
        cache.field((4, 0))
    with pytest.raises(ValueError, match="limit_bytes"):
        FieldCache(blocked, limit_bytes=0)


def test_a_cache_too_small_for_one_step_is_one_cli_line(capsys: pytest.CaptureFixture[str]) -> None:
    problem = Path(__file__).parent / "data" / "lorr" / "random.domain" / "random-example_400.json"
    code, _, err = run_main(["lifelong", str(problem), "--field-cache-mb", "1", "--horizon", "5"], capsys)
    one_line_error(code, err, "distinct fields asked for at once", "--field-cache-mb 1")
