"""A scripted OpenAI-compatible server on 127.0.0.1 that answers with log-probabilities, not text.

It reads the distance table out of each prompt (tests/oracles.py) and returns,
as the first token's ``top_logprobs``, the free letters in its own distance
order (ties by letter) with falling log-probabilities, spelled ``"A"`` or
``" A"``, mixed with tokens that are no letter. Only the first ``shown``
letters appear, so the others are absent from the top-k: the policy must put
them last in distance order. A ranking by these numbers is Greedy's ranking.
"""

from __future__ import annotations

from http.server import BaseHTTPRequestHandler
from typing import Any

from fakeopenai import ScriptedServer, send
from oracles import greedy_order, read_table


def logprob_completion(model: Any, top: list[tuple[str, float]]) -> dict[str, Any]:
    """A chat.completion body whose one token carries ``top`` as its top_logprobs."""
    entries = [{"token": t, "logprob": lp, "bytes": list(t.encode())} for t, lp in top]
    first = entries[0] if entries else {"token": "", "logprob": 0.0, "bytes": []}
    return {
        "id": "chatcmpl-logprobs", "object": "chat.completion", "created": 0, "model": model,
        "choices": [{"index": 0, "finish_reason": "length",
                     "message": {"role": "assistant", "content": first["token"]},
                     "logprobs": {"content": [{**first, "top_logprobs": entries}]}}],
        "usage": {"prompt_tokens": 40, "completion_tokens": 1, "total_tokens": 41},
    }


class LogprobServer(ScriptedServer):
    """``/v1/chat/completions`` answered with Greedy's order as log-probabilities (``shown`` letters)."""

    def __init__(self, shown: int = 3) -> None:
        self.shown = shown
        self.count = 0
        self.bodies: list[dict[str, Any]] = []
        super().__init__()

    def answer(self, handler: BaseHTTPRequestHandler, body: dict[str, Any], text: str) -> None:
        _, letters, mine, _ = read_table(text)
        order = greedy_order(letters, mine)[: self.shown]
        top: list[tuple[str, float]] = [("The", -0.05)]
        for n, lab in enumerate(order):  # falling, and one letter twice ("B" and " B") adds up
            top.append((lab if n % 2 == 0 else " " + lab, -1.0 - n))
        top.append(("\n", -9.0))
        with self.lock:
            self.count += 1
            self.bodies.append(body)
        send(handler, 200, logprob_completion(body.get("model"), top))
