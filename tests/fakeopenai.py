"""Pieces of the tests' own OpenAI-compatible servers on 127.0.0.1 (for fault injection and counting).

The real path is tested against a real llama.cpp server (test_llm_models.py); these fakes only
script what a real server will not do on demand: 429s, 5xx, hangs, garbage, counted requests, and
(:func:`drip`, :func:`endless`) responses that drip or never end. Every loop here is bounded in count
and time and ends when its server closes (:attr:`ScriptedServer.stop`).
"""

from __future__ import annotations

import json
import threading
import zlib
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


def drip(handler: BaseHTTPRequestHandler, stop: threading.Event, *, gap: float, in_headers: bool,
         most: int = 200) -> int:
    """Answer 200 one byte every ``gap`` seconds, forever as far as the client can tell: inside an endless
    header (``in_headers``) or in a body that declares a megabyte. Stops after ``most`` bytes, when
    ``stop`` is set or when the client hangs up; returns the bytes sent."""
    handler.wfile.write(b"HTTP/1.1 200 OK\r\nContent-Type: application/json\r\n")
    if in_headers:
        handler.wfile.write(b"X-Drip: ")
    else:
        handler.wfile.write(b"Content-Length: 1048576\r\n\r\n{")
    handler.wfile.flush()
    sent = 0
    try:
        while sent < most and not stop.wait(gap):
            handler.wfile.write(b"a" if in_headers else b" ")
            handler.wfile.flush()
            sent += 1
    except (BrokenPipeError, ConnectionResetError):
        pass
    handler.close_connection = True
    return sent


def endless(handler: BaseHTTPRequestHandler, stop: threading.Event, *, status: int = 200, gzip: bool = False,
            most: int = 1 << 30) -> int:
    """Answer ``status`` with a body that does not end (no length; ``most`` bytes before decompression
    at most): spaces, or with ``gzip`` a gzip stream of spaces (a bomb: about 1000 bytes out per byte
    sent). Stops when ``stop`` is set or the client hangs up; returns the bytes sent."""
    handler.send_response(status)
    handler.send_header("Content-Type", "application/json")
    if gzip:
        handler.send_header("Content-Encoding", "gzip")
    handler.send_header("Connection", "close")
    handler.end_headers()
    block = b" " * (1 << 20)
    packer = zlib.compressobj(9, zlib.DEFLATED, 31)  # wbits 31: the gzip format
    sent = 0
    try:
        handler.wfile.write(packer.compress(b"{") if gzip else b"{")
        while sent < most and not stop.is_set():
            data = packer.compress(block) + packer.flush(zlib.Z_SYNC_FLUSH) if gzip else block
            handler.wfile.write(data)
            sent += len(data)
    except (BrokenPipeError, ConnectionResetError):
        pass
    handler.close_connection = True
    return sent


class ScriptedServer:
    """An OpenAI-compatible server on 127.0.0.1 whose subclass scripts every POST in :meth:`answer`.

    A subclass sets up its own state, then calls ``super().__init__()``, which starts serving at
    :attr:`url` (ends in ``/v1``). :attr:`lock` guards what the handler threads record; :attr:`stop` is
    set when the server closes (a handler that drips or streams without end stops on it). It stops with
    :meth:`close`, or as a context manager.
    """

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.stop = threading.Event()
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
        self.stop.set()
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
