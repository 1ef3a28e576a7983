"""A scripted OpenAI-compatible server on 127.0.0.1 that answers with log-probabilities, not text.

It reads the distance table out of each prompt (tests/oracles.py) and returns,
as the first token's ``top_logprobs``, the free letters in its own distance
order (ties by letter) with falling log-probabilities, spelled ``"A"`` or
``" A"``, mixed with tokens that are no letter. Only the first ``shown``
letters appear, so the others are absent from the top-k: the policy must put
them last in distance order. A ranking by these numbers is Greedy's ranking.
"""

from __future__ import annotations

import threading
from typing import Any

from fakeopenai import Loopback, QuietHandler, read_request, send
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


class LogprobServer:
    """``/v1/chat/completions`` answered with Greedy's order as log-probabilities (``shown`` letters)."""

    def __init__(self, shown: int = 3) -> None:
        self.shown = shown
        self.count = 0
        self.bodies: list[dict[str, Any]] = []
        self.lock = threading.Lock()
        srv = self

        class Handler(QuietHandler):
            def do_POST(self) -> None:
                body, text = read_request(self)
                _, letters, mine, _ = read_table(text)
                order = greedy_order(letters, mine)[: srv.shown]
                top: list[tuple[str, float]] = [("The", -0.05)]
                for n, lab in enumerate(order):  # falling, and one letter twice ("B" and " B") adds up
                    top.append((lab if n % 2 == 0 else " " + lab, -1.0 - n))
                top.append(("\n", -9.0))
                with srv.lock:
                    srv.count += 1
                    srv.bodies.append(body)
                send(self, 200, logprob_completion(body.get("model"), top))

        self.loopback = Loopback(Handler)
        self.url = self.loopback.url

    def close(self) -> None:
        self.loopback.close()
