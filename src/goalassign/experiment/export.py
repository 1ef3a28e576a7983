"""Exports of a results store: CSV for spreadsheets, Parquet for pandas/arrow users."""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any

from ..fileio import atomic_path
from ..records import EpisodeRecord
from .store import Store

#: Episode columns exported first (then every scalar counter of the episodes' stats).
EPISODE_FIELDS = (
    "world", "strategy", "trial", "seed", "agents", "execution", "ranking", "makespan", "failed",
    "collisions", "static_makespan", "optimal_makespan", "sum_of_costs", "calls", "prompt_tokens",
    "completion_tokens", "cost_usd", "error", "wall_s", "run_id", "finished_at", "model_used",
    "initial_targets", "finished_on", "arrivals",
)
CALL_FIELDS = (
    "world", "strategy", "trial", "seq", "t", "agent", "model", "status", "cached", "prompt_tokens",
    "completion_tokens", "cost_usd", "latency_s", "record",
)


#: Episode columns that are the stats' counters (the store keeps them as columns too).
_USAGE_FIELDS = ("calls", "prompt_tokens", "completion_tokens", "cost_usd")


def _field(ep: EpisodeRecord, name: str) -> Any:
    """One exported episode column of ``ep`` (lists as JSON text)."""
    v = ep.stats.get(name) if name in _USAGE_FIELDS else getattr(ep, name)
    return json.dumps(v) if isinstance(v, list | dict) else v


def episode_records(store: Store) -> list[dict[str, Any]]:
    """One flat dict per episode (lists as JSON text, stats counters as columns)."""
    models = {s["name"]: s["model_used"] for s in store.strategies()}
    rows = []
    extra: list[str] = []
    eps = store.episodes()
    for ep in eps:
        for key, value in ep.stats.items():
            if (isinstance(value, int | float | str | bool) or value is None) and key not in EPISODE_FIELDS \
                    and key not in extra:
                extra.append(key)
    for ep in eps:
        row: dict[str, Any] = {f: models.get(ep.strategy) if f == "model_used" else _field(ep, f)
                               for f in EPISODE_FIELDS}
        for key in extra:
            v = ep.stats.get(key)
            row[key] = v if isinstance(v, int | float | str | bool) or v is None else None
        rows.append(row)
    return rows


def _write_csv(path: Path, fields: list[str], rows: list[dict[str, Any]]) -> None:
    with atomic_path(path) as tmp, tmp.open("w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=fields, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)


def _write_parquet(path: Path, fields: list[str], rows: list[dict[str, Any]]) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    columns: dict[str, list[Any]] = {f: [r.get(f) for r in rows] for f in fields}
    arrays = {}
    for f, vals in columns.items():
        try:
            arrays[f] = pa.array(vals)
        except (pa.ArrowInvalid, pa.ArrowTypeError):
            arrays[f] = pa.array([None if v is None else str(v) for v in vals], type=pa.string())
    table = pa.table(arrays) if rows else pa.table({f: pa.array([], type=pa.string()) for f in fields})
    with atomic_path(path) as tmp:
        pq.write_table(table, tmp)


def export_store(outdir: str | Path, dest: str | Path | None = None) -> list[Path]:
    """Write episodes.csv, calls.csv, episodes.parquet, calls.parquet; returns their paths."""
    src = Path(outdir)
    to = Path(dest) if dest is not None else src
    with Store(src, create=False, readonly=True) as store:
        episodes = episode_records(store)
        calls = store.calls()
    to.mkdir(parents=True, exist_ok=True)  # only once the store has been read
    ep_fields = list(EPISODE_FIELDS) + [k for r in episodes[:1] for k in r if k not in EPISODE_FIELDS]
    call_fields = list(CALL_FIELDS)
    out = [to / "episodes.csv", to / "calls.csv", to / "episodes.parquet", to / "calls.parquet"]
    _write_csv(out[0], ep_fields, episodes)
    _write_csv(out[1], call_fields, calls)
    _write_parquet(out[2], ep_fields, episodes)
    _write_parquet(out[3], call_fields, calls)
    return out
