"""Helpers of the study tests: create a study, run a real `goalassign study serve` on loopback."""

from __future__ import annotations

import csv
import json
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

GOALASSIGN = [str(Path(sys.executable).with_name("goalassign"))]


def cli(*args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    res = subprocess.run([*GOALASSIGN, *args], capture_output=True, text=True, timeout=300)
    if check:
        assert res.returncode == 0, res.stderr[-3000:]
    return res


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def links(study: Path) -> list[dict[str, str]]:
    with (study / "participants.csv").open() as fh:
        return list(csv.DictReader(fh))


class Server:
    """A running `goalassign study serve` subprocess on 127.0.0.1."""

    def __init__(self, study: Path, port: int | None = None) -> None:
        self.study = study
        self.port = port or free_port()
        self.base = f"http://127.0.0.1:{self.port}"
        self.proc = subprocess.Popen([*GOALASSIGN, "study", "serve", str(study), "--port", str(self.port)],
                                     stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                     start_new_session=True)
        deadline = time.monotonic() + 60
        while True:
            if self.proc.poll() is not None:
                raise RuntimeError(f"server exited: {self.proc.stdout.read() if self.proc.stdout else ''}")
            try:
                with urllib.request.urlopen(self.base + "/", timeout=2) as r:
                    if r.status == 200:
                        return
            except OSError:
                pass
            if time.monotonic() > deadline:
                self.stop()
                raise RuntimeError("server did not start within 60 s")
            time.sleep(0.1)

    def kill9(self) -> None:
        os.kill(self.proc.pid, signal.SIGKILL)
        self.proc.wait(timeout=10)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=10)
        if self.proc.stdout:
            self.proc.stdout.close()

    def request(self, method: str, path: str, body: Any = None, *, raw: bytes | None = None,
                headers: dict[str, str] | None = None) -> tuple[int, Any]:
        """(status, parsed JSON or bytes) of one request."""
        status, payload, _ = self.exchange(method, path, body, raw=raw, headers=headers)
        return status, payload

    def exchange(self, method: str, path: str, body: Any = None, *, raw: bytes | None = None,
                 headers: dict[str, str] | None = None) -> tuple[int, Any, Any]:
        """(status, parsed JSON or bytes, response headers) of one request (redirects not followed)."""
        data = raw if raw is not None else (None if body is None else json.dumps(body).encode())
        req = urllib.request.Request(self.base + path, data=data, method=method, headers=headers or {})
        if data is not None and not req.has_header("Content-type"):
            req.add_header("Content-Type", "application/json")
        opener = urllib.request.build_opener(_NoRedirect)
        try:
            with opener.open(req, timeout=30) as r:
                status, payload, hdrs = r.status, r.read(), r.headers
        except urllib.error.HTTPError as exc:
            status, payload, hdrs = exc.code, exc.read(), exc.headers
        ctype = hdrs.get("content-type", "")
        return status, json.loads(payload) if "json" in ctype else payload, hdrs


class _NoRedirect(urllib.request.HTTPRedirectHandler):
    """Report a redirect as its own response (the tests check the 303 of the join link)."""

    def redirect_request(self, *args: Any, **kwargs: Any) -> None:
        return None


@contextmanager
def serving(study: Path, port: int | None = None) -> Iterator[Server]:
    server = Server(study, port)
    try:
        yield server
    finally:
        server.stop()


def run_main(*args: str) -> tuple[int, str, str]:
    """(exit code, stdout, stderr) of `goalassign ARGS` run in this process (faster than a subprocess)."""
    import contextlib
    import io

    from goalassign.cli import main

    out, err = io.StringIO(), io.StringIO()
    code = 0
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            main(list(args))
        except SystemExit as exc:
            code = int(exc.code or 0)
    return code, out.getvalue(), err.getvalue()


def chrome_binaries() -> tuple[str, str] | None:
    """(chromium, chromedriver) from PATH (Debian's packages), or None."""
    import shutil

    browser = shutil.which("chromium") or shutil.which("chromium-browser")
    driver = shutil.which("chromedriver")
    return (browser, driver) if browser and driver else None


@contextmanager
def chrome(profile: Path) -> Iterator[Any]:
    """A headless Chromium at 1280x800 driven by Selenium (the caller skips when it is not installed)."""
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    found = chrome_binaries()
    assert found is not None
    opts = webdriver.ChromeOptions()
    opts.binary_location = found[0]
    for flag in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync",
                 "--no-first-run", "--window-size=1280,800", "--hide-scrollbars", f"--user-data-dir={profile}"):
        opts.add_argument(flag)
    drv = webdriver.Chrome(options=opts, service=Service(executable_path=found[1]))
    drv.set_page_load_timeout(30)
    try:
        yield drv
    finally:
        drv.quit()


def wait_for(drv: Any, cond: Any, timeout: float = 20) -> Any:
    """Selenium's WebDriverWait(...).until(cond)."""
    from selenium.webdriver.support.ui import WebDriverWait

    return WebDriverWait(drv, timeout).until(cond)


def visible(drv: Any, element_id: str) -> Any:
    """The element with ``element_id`` once it is displayed."""
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support import expected_conditions as ec

    return wait_for(drv, ec.visibility_of_element_located((By.ID, element_id)))
