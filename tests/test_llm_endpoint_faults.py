"""Endpoint faults against real loopback servers (issue 21, item 3), one table-driven CLI test per family.

Every fault is one ``error:`` line with exit 2, no traceback, no hang and no memory blow-up, and the
command writes nothing (the working folder hashes the same before and after):

1. a server that drips one byte at a time (in its headers or its body): ``--timeout`` is a total deadline
   per request, also with retries;
2. a body without end, plain, gzip-bombed or on an error status: read to the response cap at most;
3. ``Retry-After`` beyond the cap: the wait is cut to it and said once on stderr;
4. a usage whose token counts are not counts;
5. a ``base_url`` that is no address (empty, port 99999, a newline, ...): refused before any request.

The servers bind 127.0.0.1, are started by each test and stop with it (their loops end on
``ScriptedServer.stop``); caps and deadlines are small here (``$GOALASSIGN_MAX_RESPONSE_MB``,
``$GOALASSIGN_MAX_RETRY_AFTER``, ``--timeout``) so each case takes a few seconds.
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from http.server import BaseHTTPRequestHandler
from pathlib import Path
from typing import Any

import pytest

from clihelp import run_main, tree_digest
from fakeopenai import ScriptedServer, completion, drip, endless, letters_of, send
from goalassign.errors import InputError
from goalassign.world import Scenario, save_scenario

Action = tuple[Any, ...]
#: Bytes of one drip (one every 0.1 s: 20 s in all), far beyond the deadlines given here.
DRIP_MOST = 200


class FaultyEndpoint(ScriptedServer):
    """Answers the n-th chat request with ``script[n]`` (the last action repeats).

    Actions: ("ok",) a valid ranking; ("drip", in_headers) one byte every 0.1 s; ("endless", status, gzip);
    ("usage", prompt_tokens, completion_tokens) a valid answer with that usage (any JSON values);
    ("raw-usage", value) the usage itself; ("retry-after", value) HTTP 429 with that header.
    """

    def __init__(self, script: list[Action]) -> None:
        self.script = list(script)
        self.requests = 0
        self.busy = 0  # handlers still sending
        self.dripped: list[int] = []  # bytes each finished drip sent (DRIP_MOST: the client waited it out)
        super().__init__()

    def answer(self, handler: BaseHTTPRequestHandler, body: dict[str, Any], text: str) -> None:
        with self.lock:
            action = self.script[min(self.requests, len(self.script) - 1)]
            self.requests += 1
            self.busy += 1
        try:
            self._act(handler, action, body)
        except (BrokenPipeError, ConnectionResetError):
            pass
        finally:
            with self.lock:
                self.busy -= 1

    def _act(self, handler: BaseHTTPRequestHandler, action: Action, body: dict[str, Any]) -> None:
        kind = action[0]
        if kind == "drip":
            sent = drip(handler, self.stop, gap=0.1, in_headers=action[1], most=DRIP_MOST)
            with self.lock:
                self.dripped.append(sent)
        elif kind == "endless":
            endless(handler, self.stop, status=action[1], gzip=action[2])
        elif kind == "retry-after":
            send(handler, 429, {"error": {"message": "slow down", "type": "test"}}, {"Retry-After": action[1]})
        else:
            answer = json.dumps({"reasoning": "r", "explanation": "e", "ranking": letters_of(body, "AB")})
            data = completion(answer, body.get("model"), 100, 10)
            if kind == "usage":
                data["usage"] = {"prompt_tokens": action[1], "completion_tokens": action[2]}
            elif kind == "raw-usage":
                data["usage"] = action[1]
            send(handler, 200, data)


@pytest.fixture()
def folder(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """The working folder (the command's only files: one world), with loopback never proxied."""
    monkeypatch.setenv("NO_PROXY", "127.0.0.1,localhost")
    monkeypatch.setenv("no_proxy", "127.0.0.1,localhost")
    monkeypatch.chdir(tmp_path)
    sc = Scenario.from_cells(5, agents=[[0, 0], [4, 4]], goals=[[2, 1], [3, 3]], obstacles=[[2, 2]], name="w")
    save_scenario(sc, tmp_path / "w.yaml")
    return tmp_path




def simulate(folder: Path, capsys: pytest.CaptureFixture[str], url: str, *extra: str) -> tuple[int, str, str]:
    """``goalassign simulate w.yaml`` with an LLM strategy at ``url``; (exit code, stdout, stderr)."""
    args = ["simulate", "w.yaml", "--strategy", "llm", "--base-url", url, "--model", "m", "--ranking", "once",
            "--template", "compact", "--no-cache", "--json", "--concurrency", "1", *extra]
    return run_main(args, capsys)


def one_error(code: int, err: str, *, expect_code: int = 2) -> str:
    """The one ``error:`` line of a failed command (exit ``expect_code``, no traceback)."""
    assert "Traceback" not in err, err
    lines = err.strip().splitlines()
    assert code == expect_code and len(lines) == 1 and lines[0].startswith("error: "), (code, err)
    return lines[0]


@pytest.fixture()
def endpoint() -> Iterator[Any]:
    """Start :class:`FaultyEndpoint` servers in a test (``endpoint(script)``); all stop with the test."""
    servers: list[FaultyEndpoint] = []

    def start(script: list[Action]) -> FaultyEndpoint:
        servers.append(FaultyEndpoint(script))
        return servers[-1]

    yield start
    for s in servers:
        s.close()


# ----------------------------------------------------------------------------- 1. a total deadline

DEADLINE_CASES = {
    "drip-in-headers": ([("drip", True)], "1"),
    "drip-in-body": ([("drip", False)], "1"),
    "drip-in-body-no-retry": ([("drip", False)], "0"),
}


@pytest.mark.parametrize("case", DEADLINE_CASES, ids=list(DEADLINE_CASES))
def test_timeout_is_a_total_deadline_per_request(case: str, folder: Path, endpoint: Any,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    """Bytes every 0.1 s never trip a per-read timeout; the 0.5 s deadline of each attempt does. Each attempt
    is given up while its server is still dripping (a drip lasts 20 s): no wait for the end."""
    script, retries = DEADLINE_CASES[case]
    srv = endpoint(script)
    before = tree_digest(folder)
    code, out, err = simulate(folder, capsys, srv.url, "--timeout", "0.5", "--max-retries", retries)
    line = one_error(code, err)
    attempts = int(retries) + 1
    assert f"no complete response within the 0.5 s timeout ({attempts} attempt(s))" in line
    assert srv.url.removesuffix("/v1") in line and out == ""
    assert srv.requests == attempts  # the retry was made
    assert tree_digest(folder) == before
    srv.close()  # the drips still going end now
    for _ in range(100):  # bounded (10 s): until every handler has finished
        if len(srv.dripped) == attempts:
            break
        time.sleep(0.1)  # not srv.stop.wait: close() has set it, so it would not wait at all
    assert len(srv.dripped) == attempts and max(srv.dripped) < DRIP_MOST  # every drip was cut short


# ----------------------------------------------------------------------------- 2. a capped body

SIZE_CASES = {
    "endless-body": (200, False, "1"),
    "gzip-bomb": (200, True, "1"),
    "gzip-bomb-default-cap": (200, True, None),
    "endless-error-body": (500, False, "1"),
    "gzip-bomb-error-body": (503, True, "1"),
}


@pytest.mark.parametrize("case", SIZE_CASES, ids=list(SIZE_CASES))
def test_response_size_is_capped(case: str, folder: Path, endpoint: Any, capsys: pytest.CaptureFixture[str],
                                 monkeypatch: pytest.MonkeyPatch) -> None:
    """A body that never ends, or inflates without end, is read (streamed) to the cap, then refused: one
    request, not retried, never a result."""
    status, gzip, cap_mb = SIZE_CASES[case]
    if cap_mb is not None:
        monkeypatch.setenv("GOALASSIGN_MAX_RESPONSE_MB", cap_mb)
    srv = endpoint([("endless", status, gzip)])
    before = tree_digest(folder)
    code, out, err = simulate(folder, capsys, srv.url, "--timeout", "30", "--max-retries", "2")
    line = one_error(code, err)
    assert f"over the {cap_mb or 16} MiB cap" in line and "does not answer as the API does" in line
    assert srv.requests == 1 and out == ""
    assert tree_digest(folder) == before


# ----------------------------------------------------------------------------- 3. Retry-After beyond the cap

RETRY_AFTER_CASES = {
    "seconds": "100000",
    "infinite": "inf",
    "huge-exponent": "1e400",
    "http-date": "Fri, 31 Dec 2100 23:59:59 GMT",
}


@pytest.mark.parametrize("case", RETRY_AFTER_CASES, ids=list(RETRY_AFTER_CASES))
def test_retry_after_is_capped_and_said(case: str, folder: Path, endpoint: Any,
                                        capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    """Two 429s asking for days: each retry waits the cap (0.2 s here, 60 s by default), stderr says so in one
    line, once, and the request then succeeds."""
    monkeypatch.setenv("GOALASSIGN_MAX_RETRY_AFTER", "0.2")
    srv = endpoint([("retry-after", RETRY_AFTER_CASES[case])] * 2 + [("ok",)])
    code, out, err = simulate(folder, capsys, srv.url, "--max-retries", "3")
    assert code == 0 and "Traceback" not in err, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("note: ") and "(Retry-After)" in lines[0], err
    assert "each retry waits at most 0.2 s" in lines[0]
    assert json.loads(out.strip().splitlines()[-1])["retries"] == 2 and srv.requests == 4  # 2 agents, 2 retries


def test_retry_after_that_never_ends_fails_the_request(folder: Path, endpoint: Any,
                                                       capsys: pytest.CaptureFixture[str],
                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    """429 after every retry: the note, then the failed request's one error line (exit 1: a request that
    failed for good, as every HTTP status error; the run's rerun retries it)."""
    monkeypatch.setenv("GOALASSIGN_MAX_RETRY_AFTER", "0.1")
    srv = endpoint([("retry-after", "100000")])
    code, out, err = simulate(folder, capsys, srv.url, "--max-retries", "2")
    assert "Traceback" not in err and code == 1 and out == ""
    note, error = err.strip().splitlines()
    assert note.startswith("note: ") and "asked to wait 100000 s" in note
    assert error.startswith("error: ") and "429" in error
    assert srv.requests == 6  # both agents of the step asked, each three times


def test_a_bad_retry_after_setting_is_one_line(folder: Path, capsys: pytest.CaptureFixture[str],
                                               monkeypatch: pytest.MonkeyPatch) -> None:
    for value in ("soon", "-1", "nan", "inf"):
        monkeypatch.setenv("GOALASSIGN_MAX_RETRY_AFTER", value)
        line = one_error(*simulate(folder, capsys, "http://127.0.0.1:9/v1")[::2])
        assert "$GOALASSIGN_MAX_RETRY_AFTER must be a positive number" in line


# ----------------------------------------------------------------------------- 4. usage that is not a count

USAGE_CASES: dict[str, Action] = {
    "text": ("usage", "12", 3),
    "fraction": ("usage", 1.5, 3),
    "negative-prompt": ("usage", -3, 3),
    "negative-completion": ("usage", 12, -1),
    "boolean": ("usage", True, 3),
    "too-large": ("usage", 10**12, 3),
    "object": ("usage", {"n": 1}, 3),
    "usage-is-text": ("raw-usage", "zzz"),
    "usage-is-a-list": ("raw-usage", [1, 2]),
}


@pytest.mark.parametrize("case", USAGE_CASES, ids=list(USAGE_CASES))
def test_usage_that_is_not_a_token_count(case: str, folder: Path, endpoint: Any,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    srv = endpoint([USAGE_CASES[case]])
    before = tree_digest(folder)
    line = one_error(*simulate(folder, capsys, srv.url)[::2])
    assert "not a token count" in line or "not an object of token counts" in line
    assert "does not answer as the API does" in line
    assert tree_digest(folder) == before


def test_bad_usage_after_the_endpoint_answered_is_a_failed_request(tmp_path: Path, endpoint: Any,
                                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    """Once the endpoint has answered, a bad usage fails that request only (an episode error, never counted)."""
    from goalassign.llm.backends import BackendError, OpenAIBackend, Request

    monkeypatch.setenv("NO_PROXY", "127.0.0.1")
    srv = endpoint([("ok",), ("usage", -5, 1), ("usage", None, None)])
    backend = OpenAIBackend(srv.url, "m", timeout=5, max_retries=0)
    try:
        request = Request(messages=[{"role": "user", "content": "You are agent 1"}])
        first = backend.complete(request)
        assert (first.prompt_tokens, first.completion_tokens) == (100, 10)
        with pytest.raises(BackendError, match="usage.prompt_tokens is -5") as info:
            backend.complete(request)
        assert not info.value.fatal and info.value.kind == "protocol"
        third = backend.complete(request)  # null counts: the endpoint gives none (0), as servers without usage
        assert (third.prompt_tokens, third.completion_tokens) == (0, 0)
    finally:
        backend.close()


# ----------------------------------------------------------------------------- 5. addresses that are none

URL_CASES = {
    "empty": ("", "may not be empty"),
    "blank": ("   ", "empty"),
    "port-99999": ("http://127.0.0.1:99999/v1", "port must be a number from 1 to 65535"),
    "port-0": ("http://127.0.0.1:0/v1", "port must be a number from 1 to 65535"),
    "port-text": ("http://127.0.0.1:http/v1", "port must be a number from 1 to 65535"),
    "newline": ("http://127.0.0.1:8080/v1\nHost: evil", "has a control character or a space"),
    "tab": ("http://127.0.0.1:8080/\tv1", "has a control character or a space"),
    "no-scheme": ("127.0.0.1:8080/v1", "must start with http:// or https://"),
    "ftp": ("ftp://127.0.0.1/v1", "must start with http:// or https://"),
    "no-host": ("http://:8080/v1", "has no host"),
    "bad-ipv6": ("http://[::1/v1", "base_url"),
}


@pytest.mark.parametrize("case", URL_CASES, ids=list(URL_CASES))
def test_a_base_url_that_is_no_address(case: str, folder: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Refused in one line before any work (nothing asked, nothing written), never the embedded model."""
    url, problem = URL_CASES[case]
    before = tree_digest(folder)
    code, out, err = simulate(folder, capsys, url)
    line = one_error(code, err)
    assert problem in line and "\n" not in line and out == ""
    assert tree_digest(folder) == before


def test_the_backend_boundary_refuses_them_too(monkeypatch: pytest.MonkeyPatch) -> None:
    """Whatever reaches the library (an experiment row, the environment): the same one-line refusal."""
    from goalassign.llm.backends import OpenAIBackend, capabilities, public_url, resolve_backend

    for url, _ in URL_CASES.values():
        with pytest.raises(InputError) as info:
            resolve_backend(None, url)
        assert "\n" not in str(info.value)
        assert public_url(url).isprintable()  # shown safely, never a traceback
    with pytest.raises(InputError, match="base_url is empty"):
        capabilities(None, "")  # not the embedded model
    monkeypatch.setenv("OPENAI_BASE_URL", "http://127.0.0.1:99999/v1")
    with pytest.raises(InputError, match=r"\$OPENAI_BASE_URL 'http://127.0.0.1:99999/v1': the port"):
        OpenAIBackend(None, "m")
    assert resolve_backend(None, "http://user:pw@127.0.0.1:8080/v1?key=1") == "openai"


LOGPROB_CASES: dict[str, tuple[Action, str]] = {
    "gzip-bomb": (("endless", 200, True), "over the 1 MiB cap"),
    "negative-usage": (("usage", -1, 1), "usage.prompt_tokens is -1"),
    "drip": (("drip", False), "no complete response within the 0.5 s timeout (1 attempt(s))"),
}


@pytest.mark.parametrize("case", LOGPROB_CASES, ids=list(LOGPROB_CASES))
def test_log_probability_calls_are_bounded_too(case: str, folder: Path, endpoint: Any,
                                               capsys: pytest.CaptureFixture[str],
                                               monkeypatch: pytest.MonkeyPatch) -> None:
    """``--ranking-method logprobs`` asks through the same bounded client and checks the same usage."""
    monkeypatch.setenv("GOALASSIGN_MAX_RESPONSE_MB", "1")
    action, problem = LOGPROB_CASES[case]
    srv = endpoint([action])
    before = tree_digest(folder)
    line = one_error(*simulate(folder, capsys, srv.url, "--ranking-method", "logprobs", "--timeout", "0.5",
                               "--max-retries", "0")[::2])
    assert problem in line and srv.requests == 1
    assert tree_digest(folder) == before
