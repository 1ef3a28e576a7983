"""Credentials never reach a file: URLs are masked in the store, records, exports and reports.

A loopback OpenAI-compatible server receives the real key (from an environment variable) while
the endpoint URL itself carries credentials (user info and ``?api_key=``); afterwards no file
under the run's folder holds any of the three secrets, and a second key for the same endpoint is
the same strategy (same fingerprint) answered from the same cache.
"""

from __future__ import annotations

import base64
import json
import os
import subprocess
import sys
from collections.abc import Iterator
from http.server import BaseHTTPRequestHandler
from pathlib import Path
from typing import Any

import pytest

from fakeopenai import ScriptedServer, completion, letters_of, send
from goalassign.redact import MASK, mask_data, mask_text, mask_url

KEY = "sk-REALKEY-0123456789abcdef"
URL_PASSWORD = "sk-URLPASSWORD-0123456789"
URL_QUERY_KEY = "sk-QUERYKEY-0123456789"


class KeyServer(ScriptedServer):
    """Answers every chat completion with the goals in letter order; remembers what it received."""

    def __init__(self) -> None:
        self.auth: list[str] = []
        self.paths: list[str] = []
        super().__init__()
        self.port = int(self.loopback.url.split(":")[2].split("/")[0])

    def secret_url(self, password: str, query_key: str) -> str:
        return f"http://user:{password}@127.0.0.1:{self.port}/v1?api_key={query_key}"

    def answer(self, handler: BaseHTTPRequestHandler, body: dict[str, Any], text: str) -> None:
        with self.lock:
            self.auth.append(handler.headers.get("Authorization", ""))
            self.paths.append(handler.path)
        answer = {"reasoning": "nearest first", "explanation": "closest", "ranking": letters_of(body)}
        send(handler, 200, completion(json.dumps(answer), body.get("model", "fake"), 40, 10))


@pytest.fixture()
def server() -> Iterator[KeyServer]:
    srv = KeyServer()
    yield srv
    srv.close()


def test_mask_url() -> None:
    assert mask_url("http://user:pw@host:8080/v1?api_key=sk-1&model=x") == f"http://{MASK}@host:8080/v1?api_key={MASK}&model=x"
    assert mask_url("https://h/v1?token=t&Access-Token=a&sig=s&page=2") == \
        f"https://h/v1?token={MASK}&Access-Token={MASK}&sig={MASK}&page=2"
    for plain in ("http://127.0.0.1:8080/v1", "https://api.openai.com/v1/", "http://h/v1?model=m", "not a url", ""):
        assert mask_url(plain) == plain  # unchanged, character for character
    assert mask_url("http://a:b@h/v1") == mask_url("http://c:d@h/v1")  # one endpoint, one identity
    assert mask_text("failed: http://u:p@h/v1?key=k, retrying") == f"failed: http://{MASK}@h/v1?key={MASK}, retrying"
    assert mask_data({"a": ["http://u:p@h/x"], "b": 3}) == {"a": [f"http://{MASK}@h/x"], "b": 3}


def test_fingerprint_and_options_mask_base_url() -> None:
    from goalassign.spec import StrategySpec

    a = StrategySpec(policy="llm", base_url="http://u:pw1xyz@h/v1?api_key=qk1xyz", model="m")
    b = StrategySpec(policy="llm", base_url="http://u:pw2xyz@h/v1?api_key=qk2xyz", model="m")
    plain = StrategySpec(policy="llm", base_url="http://h/v1", model="m")
    assert a.fingerprint() == b.fingerprint() != plain.fingerprint()
    assert "1xyz" not in json.dumps(a.options()) and a.base_url is not None and "pw1xyz" in a.base_url


def run_cli(*args: str, env: dict[str, str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-c", "from goalassign.cli import main; main()", *args],
                          capture_output=True, text=True, env=env, timeout=300)


def secrets_in(folder: Path) -> list[tuple[str, str]]:
    found = []
    for p in sorted(folder.rglob("*")):
        if p.is_file():
            data = p.read_bytes()
            found += [(str(p), s) for s in (KEY, URL_PASSWORD, URL_QUERY_KEY) if s.encode() in data]
    return found


def test_no_secret_reaches_a_file(server: KeyServer, tmp_path: Path) -> None:
    out = tmp_path / "run"
    exp = tmp_path / "exp.yaml"
    # 'keyed' sends the key from GA_SECRET_KEY (Bearer); 'in-url' has credentials in its URL, which
    # the SDK sends as Basic auth (user info) and in the request path (the query). Another model, so
    # that its answers do not come from the cache entries of 'keyed' (credentials are not part of
    # an endpoint's identity).
    exp.write_text(f"""
worlds: {{preset: paper, count: 3, seed: 1}}
strategies:
  - {{name: greedy, policy: greedy}}
  - {{name: keyed, policy: llm, backend: openai, model: fake-model, api_key_env: GA_SECRET_KEY,
     base_url_env: GA_PLAIN_URL, ranking: once, image: false, concurrency: 1}}
  - {{name: in-url, policy: llm, backend: openai, model: fake-model-2, api_key_env: GA_SECRET_KEY,
     base_url_env: GA_SECRET_URL, ranking: once, image: false, concurrency: 1}}
  - {{name: in-file, policy: llm, backend: openai, model: fake-model-3, api_key_env: GA_SECRET_KEY,
     base_url: "{{url}}", ranking: once, image: false, concurrency: 1}}
llm_concurrency: 1
out: {out}
""".replace("{url}", server.secret_url(URL_PASSWORD, URL_QUERY_KEY)))
    env = dict(os.environ, GA_SECRET_KEY=KEY, GA_PLAIN_URL=server.loopback.url,
               GA_SECRET_URL=server.secret_url(URL_PASSWORD, URL_QUERY_KEY),
               NO_PROXY="127.0.0.1,localhost", no_proxy="127.0.0.1,localhost")
    env.pop("OPENAI_API_KEY", None)
    done = run_cli("run", str(exp), "--workers", "1", env=env)
    assert done.returncode == 0, done.stderr
    n = len(server.auth)
    basic = "Basic " + base64.b64encode(f"user:{URL_PASSWORD}".encode()).decode()
    assert f"Bearer {KEY}" in server.auth and basic in server.auth  # the real secrets reached the server
    assert any(URL_QUERY_KEY in p for p in server.paths)
    for cmd in (["report", str(out)], ["export", str(out)]):
        done_cmd = run_cli(*cmd, env=env)
        assert done_cmd.returncode == 0, done_cmd.stderr
    assert (out / "results.sqlite").exists() and (out / "llm-records").is_dir() and (out / "episodes.csv").exists()
    assert secrets_in(out) == []
    for text in (done.stdout, done.stderr):
        assert KEY not in text and URL_PASSWORD not in text and URL_QUERY_KEY not in text
    import sqlite3

    con = sqlite3.connect(out / "results.sqlite")
    (options,) = con.execute("SELECT options FROM strategies WHERE name='in-url'").fetchone()
    costs = con.execute("SELECT COUNT(*), COUNT(cost_usd), SUM(cost_usd) FROM calls").fetchone()
    con.close()
    assert json.loads(options)["base_url"] == f"http://{MASK}@127.0.0.1:{server.port}/v1?api_key={MASK}"
    assert costs[0] > 0 and costs[0] == costs[1] and costs[2] == 0  # cost_usd filled: 0 on loopback

    # Other credentials for the same endpoint: the same strategy (no "other options" refusal), and
    # every answer comes from the cache, so the server sees no new request.
    exp.write_text(exp.read_text().replace(server.secret_url(URL_PASSWORD, URL_QUERY_KEY),
                                           server.secret_url(URL_PASSWORD + "y", URL_QUERY_KEY + "y")))
    other = run_cli("run", str(exp), "--workers", "1", "--no-report",
                    env=dict(env, GA_SECRET_KEY=KEY + "-other",
                             GA_SECRET_URL=server.secret_url(URL_PASSWORD + "x", URL_QUERY_KEY + "x")))
    assert other.returncode == 0, other.stderr
    assert len(server.auth) == n
    assert secrets_in(out) == []
