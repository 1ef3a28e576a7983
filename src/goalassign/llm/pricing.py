"""Token prices behind the estimated ``cost_usd`` of LLM strategies.

Prices are US dollars per million tokens, ``(input, output)``. The defaults
are OpenAI's list prices (standard tier, no cached-input discount) at the time
of writing; they change, so override them with a YAML (or JSON) file, given as
``--prices FILE`` or in ``$GOALASSIGN_PRICES``::

    gpt-4.1: {input: 2.00, output: 8.00}
    my-local-model: {input: 0, output: 0}

A model name matches its entry exactly or by the longest entry it starts with
(``gpt-4.1-2025-04-14`` -> ``gpt-4.1``). An in-process backend (``llama-cpp``:
``Capabilities.local``) and servers on this machine (localhost) cost nothing; any other unknown model
has no price and no ``cost_usd``.
"""

from __future__ import annotations

import os
from pathlib import Path
from urllib.parse import urlsplit

from ..errors import InputError
from ..fileio import read_data
from .backends import BACKENDS

ENV = "GOALASSIGN_PRICES"

#: model -> (USD per 1M input tokens, USD per 1M output tokens)
DEFAULT_PRICES: dict[str, tuple[float, float]] = {
    "gpt-4.1": (2.00, 8.00),
    "gpt-4.1-mini": (0.40, 1.60),
    "gpt-4.1-nano": (0.10, 0.40),
    "gpt-4o": (2.50, 10.00),
    "gpt-4o-mini": (0.15, 0.60),
    "o3": (2.00, 8.00),
    "o4-mini": (1.10, 4.40),
    "gpt-5": (1.25, 10.00),
    "gpt-5-mini": (0.25, 2.00),
    "gpt-5-nano": (0.05, 0.40),
}

_LOCAL_HOSTS = {"localhost", "127.0.0.1", "::1", "0.0.0.0"}


def load_prices(path: str | Path | None = None) -> dict[str, tuple[float, float]]:
    """Defaults updated by the file ``path`` (or ``$GOALASSIGN_PRICES``)."""
    prices = dict(DEFAULT_PRICES)
    src = path if path is not None else os.environ.get(ENV)
    if not src:
        return prices
    p = Path(src)
    data = read_data(p)
    if not isinstance(data, dict):
        raise InputError("a price file maps model names to {input: USD, output: USD} per 1M tokens", p)
    for model, entry in data.items():
        try:
            if isinstance(entry, dict):
                prices[str(model)] = (float(entry["input"]), float(entry["output"]))
            else:
                inp, out = entry
                prices[str(model)] = (float(inp), float(out))
        except (KeyError, TypeError, ValueError):
            raise InputError(f"price of {model!r} must be {{input: USD, output: USD}} per 1M tokens", p) from None
    return prices


def price_of(model: str | None, backend: str, base_url: str | None = None,
             prices: dict[str, tuple[float, float]] | None = None) -> tuple[float, float] | None:
    """(input, output) USD per 1M tokens, ``(0, 0)`` for local models, None if unknown."""
    caps = BACKENDS.get(backend)
    if caps is not None and caps.capabilities.local:
        return (0.0, 0.0)
    if (urlsplit(base_url or "").hostname or "") in _LOCAL_HOSTS:
        return (0.0, 0.0)
    table = prices if prices is not None else load_prices()
    name = (model or "").strip()
    if name in table:
        return table[name]
    best = max((k for k in table if name.startswith(k)), key=len, default=None)
    return table[best] if best is not None else None


def cost_usd(prompt_tokens: int, completion_tokens: int, price: tuple[float, float] | None) -> float | None:
    if price is None:
        return None
    return (prompt_tokens * price[0] + completion_tokens * price[1]) / 1e6
