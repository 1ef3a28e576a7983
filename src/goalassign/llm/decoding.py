"""How an LLM strategy decodes: temperature, seed, structured output, token cap, bad answers.

Each builtin template has its own defaults, and a strategy's explicit options
override them field by field:

============  ==============  =====  ==============================  ==========  ============
template      temperature     seed   structured output               max_tokens  on_bad_answer
============  ==============  =====  ==============================  ==========  ============
``paper``     1e-7            not    ``none``: free text, JSON from   no cap      ``distance``
                              sent   the fenced block (the paper's)
``informed``  0               sent   ``json_schema`` on OpenAI,       1024 / 256  ``distance``
``compact``                          ``json_object`` + schema on      (openai /
                                     other endpoints and llama-cpp    llama-cpp)
============  ==============  =====  ==============================  ==========  ============

``temperature: server-default`` sends no temperature at all, so the server's own
default applies (the reference code's LLaVA call sent no options: Ollama's
default sampling). The ``paper`` decoding sends no seed, as the reference code
did not; the seed that would have been sent is still recorded with each call.
``llm_seed`` sends its seed under every template. A template file of your own
gets the ``informed`` defaults. ``max_tokens: 0`` asks for no cap (the model's
maximum). The resolved decoding is part of a strategy's fingerprint, so
changing a default is a new strategy.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING, Any

from ..vocab import OnBadAnswer, Structured

if TYPE_CHECKING:
    from ..spec import StrategySpec

#: The paper's temperature: "about 0", sent as 1e-7 by the authors' code.
PAPER_TEMPERATURE = 1e-7
#: The ``temperature`` value that sends none (the server's default sampling).
SERVER_DEFAULT = "server-default"


@dataclass(frozen=True)
class Decoding:
    """The resolved decoding of one LLM strategy (``temperature`` None: none sent, the server's default;
    ``max_tokens`` None: no cap; ``send_seed`` False: the seed is recorded, not sent)."""

    temperature: float | None
    structured: Structured
    max_tokens: int | None
    on_bad_answer: OnBadAnswer
    send_seed: bool = True

    def to_dict(self) -> dict[str, Any]:
        """The fields (``send_seed`` only when False: a decoding that sends its seed keeps the fingerprint
        it had before the field existed)."""
        out = asdict(self)
        if self.send_seed:
            del out["send_seed"]
        return out


def resolve_decoding(spec: StrategySpec, *, local: bool) -> Decoding:
    """The decoding of ``spec``: its own options, else its template's defaults (see the module docstring)."""
    from .backends import default_structured

    paper = (spec.template or "paper") == "paper"
    temperature: float | None
    if isinstance(spec.temperature, str):  # SERVER_DEFAULT, the one word the spec accepts
        temperature = None
    elif spec.temperature is not None:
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
    send_seed = spec.llm_seed is not None or not paper
    return Decoding(temperature, structured, max_tokens, spec.on_bad_answer or "distance", send_seed)
