"""Pieces of the tests' own OpenAI-compatible servers on 127.0.0.1 (for fault injection and counting).

The real path is tested against a real llama.cpp server (test_llm_models.py); these fakes only
script what a real server will not do on demand: 429s, 5xx, hangs, garbage, counted requests.
"""

from __future__ import annotations

import json
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any


class QuietHandler(BaseHTTPRequestHandler):
    """A request handler that logs nothing (the test servers' base class)."""

    def log_message(self, *args: Any) -> None:
        pass


def read_request(handler: BaseHTTPRequestHandler) -> tuple[dict[str, Any], str]:
    """A chat request's JSON body and its prompt text (the first message's text part)."""
    body = json.loads(handler.rfile.read(int(handler.headers.get("Content-Length", 0))) or b"{}")
    content = body["messages"][0]["content"]
    return body, content if isinstance(content, str) else content[0]["text"]


def letters_of(body: dict[str, Any], default: str = "ABC") -> list[str]:
    """The remaining goal letters, from the request's answer schema (else ``default``)."""
    fmt = body.get("response_format") or {}
    schema = (fmt.get("json_schema") or {}).get("schema") or fmt.get("schema") or {}
    items = ((schema.get("properties") or {}).get("ranking") or {}).get("items") or {}
    return list(items.get("enum") or default)


def completion(content: str, model: Any, prompt_tokens: int, completion_tokens: int,
               finish_reason: str = "stop") -> dict[str, Any]:
    """A chat.completion response body with one assistant message."""
    return {
        "id": "chatcmpl-fake", "object": "chat.completion", "created": 0, "model": model,
        "choices": [{"index": 0, "finish_reason": finish_reason,
                     "message": {"role": "assistant", "content": content}}],
        "usage": {"prompt_tokens": prompt_tokens, "completion_tokens": completion_tokens,
                  "total_tokens": prompt_tokens + completion_tokens},
    }


def send(handler: BaseHTTPRequestHandler, status: int, data: bytes | dict[str, Any],
         headers: dict[str, str] | None = None) -> None:
    """Write one HTTP response (a dict is sent as JSON)."""
    body = json.dumps(data).encode() if isinstance(data, dict) else data
    handler.send_response(status)
    for k, v in (headers or {}).items():
        handler.send_header(k, v)
    handler.send_header("Content-Type", "application/json")
    handler.send_header("Content-Length", str(len(body)))
    handler.end_headers()
    handler.wfile.write(body)


class ScriptedServer:
    """An OpenAI-compatible server on 127.0.0.1 whose subclass scripts every POST in :meth:`answer`.

    A subclass sets up its own state, then calls ``super().__init__()``, which starts serving at
    :attr:`url` (ends in ``/v1``). :attr:`lock` guards what the handler threads record. It stops with
    :meth:`close`, or as a context manager.
    """

    def __init__(self) -> None:
        self.lock = threading.Lock()
        srv = self

        class Handler(QuietHandler):
            def do_POST(self) -> None:
                body, text = read_request(self)
                srv.answer(self, body, text)

        self.loopback = Loopback(Handler)
        self.url = self.loopback.url

    def answer(self, handler: BaseHTTPRequestHandler, body: dict[str, Any], text: str) -> None:
        """Send the response to one chat request (``body``, its prompt ``text``) with :func:`send`."""
        raise NotImplementedError

    def close(self) -> None:
        self.loopback.close()

    def __enter__(self) -> ScriptedServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class Loopback:
    """Serve ``handler`` on a free 127.0.0.1 port in a daemon thread; ``url`` ends in /v1."""

    def __init__(self, handler: type[BaseHTTPRequestHandler]) -> None:
        self.server = ThreadingHTTPServer(("127.0.0.1", 0), handler)
        self.server.daemon_threads = True
        self.url = f"http://127.0.0.1:{self.server.server_address[1]}/v1"
        self.thread = threading.Thread(target=self.server.serve_forever, daemon=True)
        self.thread.start()

    def close(self) -> None:
        self.server.shutdown()
        self.server.server_close()
