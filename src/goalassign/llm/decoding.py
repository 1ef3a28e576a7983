"""How an LLM strategy decodes: temperature, structured output, token cap, bad answers.

Each builtin template has its own defaults, and a strategy's explicit options
override them field by field:

============  ===========  ==============================  ==========  ============
template      temperature  structured output               max_tokens  on_bad_answer
============  ===========  ==============================  ==========  ============
``paper``     1e-7         ``none``: free text, JSON from   no cap      ``distance``
                           the fenced block (the paper's)
``informed``  0            ``json_schema`` on OpenAI,       1024 / 256  ``distance``
``compact``                ``json_object`` + schema on      (openai /
                           other endpoints and llama-cpp    llama-cpp)
============  ===========  ==============================  ==========  ============

A template file of your own gets the ``informed`` defaults. ``max_tokens: 0``
asks for no cap (the model's maximum). The resolved decoding is part of a
strategy's fingerprint, so changing a default is a new strategy.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING, Any

from ..vocab import OnBadAnswer, Structured

if TYPE_CHECKING:
    from ..spec import StrategySpec

#: The paper's temperature: "about 0", sent as 1e-7 by the authors' code.
PAPER_TEMPERATURE = 1e-7


@dataclass(frozen=True)
class Decoding:
    """The resolved decoding of one LLM strategy (``max_tokens`` None: no cap)."""

    temperature: float
    structured: Structured
    max_tokens: int | None
    on_bad_answer: OnBadAnswer

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def resolve_decoding(spec: StrategySpec, *, local: bool) -> Decoding:
    """The decoding of ``spec``: its own options, else its template's defaults (see the module docstring)."""
    from .backends import default_structured

    paper = (spec.template or "paper") == "paper"
    if spec.temperature is not None:
        temperature = float(spec.temperature)
    else:
        temperature = PAPER_TEMPERATURE if paper else 0.0
    structured: Structured
    if spec.structured is not None:
        structured = spec.structured
    elif paper:
        structured = "none"
    else:
        structured = "json_object" if local else default_structured(spec.base_url)  # type: ignore[assignment]
    if spec.max_tokens is not None:
        max_tokens: int | None = spec.max_tokens or None
    else:
        max_tokens = None if paper else (256 if local else 1024)
    return Decoding(temperature, structured, max_tokens, spec.on_bad_answer or "distance")
