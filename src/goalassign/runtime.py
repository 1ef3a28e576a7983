"""Run-time options that do not change results (so they are not part of a strategy's fingerprint)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class Runtime:
    """Where LLM policies cache and record, and whether they may call a model at all.

    ``cache_path``: SQLite file of the model-call cache (None: the user cache
    folder, ``~/.cache/goalassign/llm-cache.sqlite``, or ``$GOALASSIGN_CACHE``).
    ``use_cache``: False bypasses the cache (``--no-cache``).
    ``records_dir``: folder for JSONL call records and content-addressed images.
    ``dry_run``: build prompts (and images) but call no model.
    """

    cache_path: Path | None = None
    use_cache: bool = True
    records_dir: Path | None = None
    dry_run: bool = False
