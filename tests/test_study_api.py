"""The study server's JSON API on loopback: tokens, validation, double answers, body limits, load."""

from __future__ import annotations

import contextlib
import csv
import http.client
import json
import sqlite3
import threading
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

from goalassign.study.config import parse_study
from goalassign.study.create import create_study
from studyhelp import Server, links, run_main, serving


@pytest.fixture(scope="module")
def study(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("api") / "study"
    cfg = parse_study({"worlds": {"preset": "paper", "count": 2, "seed": 1}, "participants": 200,
                       "conditions": [{"name": "dist", "distances": True}, {"name": "blind", "distances": False}]})
    create_study(cfg, out)
    return out


@pytest.fixture(scope="module")
def server(study: Path) -> Iterator[Server]:
    with serving(study) as s:
        yield s


def _answers(study: Path) -> dict[int, str]:
    con = sqlite3.connect(study / "study.sqlite")
    try:
        return {int(i): a for i, a in con.execute("SELECT id, answer FROM tasks WHERE answer IS NOT NULL")}
    finally:
        con.close()


def _full(task: dict) -> dict[str, str]:
    return {str(a): task["letters"][i] for i, a in enumerate(task["agents"])}


def test_unknown_tokens_are_404(server: Server, study: Path) -> None:
    for method, path, body in (("GET", "/api/nope/task", None), ("POST", "/api/nope/answer", {"task": 1}),
                               ("GET", "/api/nope/image/1", None), ("GET", "/api/admin/nope/progress", None)):
        status, data = server.request(method, path, body)
        assert status == 404 and "error" in data
    for path in ("/p/nope", "/admin/nope", "/p/" + "x" * 5000):
        assert server.request("GET", path)[0] == 404
    admin = (study / "admin.txt").read_text().strip().rsplit("/", 1)[1]
    status, data = server.request("GET", f"/api/admin/{admin}/progress")
    assert status == 200 and len(data["participants"]) == 200
    status, page = server.request("GET", f"/admin/{admin}")
    assert status == 200 and b'<table id="progress">' in page and b"<th>P200</th>" in page
    # the admin token is not a participant token, nor the other way round
    assert server.request("GET", f"/api/{admin}/task")[0] == 404
    assert server.request("GET", f"/admin/{links(study)[0]['token']}")[0] == 404


def test_conditions_counterbalanced(study: Path, server: Server) -> None:
    people = links(study)
    assert sorted(p["condition"] for p in people).count("dist") == 100
    assert len({p["token"] for p in people}) == 200 and all(len(p["token"]) >= 20 for p in people)
    seen = {}
    for p in people:
        status, task = server.request("GET", f"/api/{p['token']}/task?peek=1")
        seen[p["condition"]] = task
    assert "distances" in seen["dist"] and "distances" not in seen["blind"]


def test_bad_bodies_are_400_and_store_nothing(server: Server, study: Path) -> None:
    token = links(study)[0]["token"]
    status, task = server.request("GET", f"/api/{token}/task")
    assert status == 200 and task["practice"] is True
    good = _full(task)
    k = len(good)
    bad_bodies = [
        {"task": task["task"]},                                              # missing assignment
        {"assignment": good},                                                # missing task
        {"task": str(task["task"]), "assignment": good},                     # task not an integer
        {"task": task["task"] + 1, "assignment": good},                      # wrong task
        {"task": task["task"], "assignment": {**good, "1": "Z"}},            # unknown letter
        {"task": task["task"], "assignment": {**good, "2": good["1"]}},      # duplicate goal
        {"task": task["task"], "assignment": {a: g for a, g in good.items() if a != str(k)}},  # missing agent
        {"task": task["task"], "assignment": {**good, str(k + 1): "A"}},     # unknown agent
        {"task": task["task"], "ranking": list(good.values())},              # wrong mode
        {"task": task["task"], "assignment": good, "token": token},          # unknown field
        {"task": task["task"], "assignment": list(good.values())},           # wrong type
        [1, 2, 3],
    ]
    before = _answers(study)
    for body in bad_bodies:
        status, data = server.request("POST", f"/api/{token}/answer", body)
        assert status == 400, body
        assert isinstance(data["error"], str) and "\n" not in data["error"] and data["error"]
    for raw in (b"{not json", b"[" * 8000, b"\xff\xfe{}", b""):
        status, data = server.request("POST", f"/api/{token}/answer", raw=raw)
        assert status == 400 and "JSON" in data["error"], raw[:10]
    assert _answers(study) == before
    # the answer is still accepted afterwards
    assert server.request("POST", f"/api/{token}/answer", {"task": task["task"], "assignment": good})[0] == 200


def test_double_answer_is_409_and_keeps_the_first(server: Server, study: Path) -> None:
    token = links(study)[1]["token"]
    _, task = server.request("GET", f"/api/{token}/task")
    first = _full(task)
    assert server.request("POST", f"/api/{token}/answer", {"task": task["task"], "assignment": first})[0] == 200
    second = dict(zip(first, reversed(list(first.values())), strict=True))
    status, data = server.request("POST", f"/api/{token}/answer", {"task": task["task"], "assignment": second})
    assert status == 409 and "already answered" in data["error"]
    assert json.loads(_answers(study)[task["task"]]) == {"assignment": first}
    # another participant cannot answer or see this participant's task
    other = links(study)[2]["token"]
    assert server.request("GET", f"/api/{other}/image/{task['task']}")[0] == 404
    status, _ = server.request("POST", f"/api/{other}/answer", {"task": task["task"], "assignment": first})
    assert status == 400
    assert json.loads(_answers(study)[task["task"]]) == {"assignment": first}


def test_oversized_bodies_are_refused(server: Server, study: Path) -> None:
    token = links(study)[3]["token"]
    _, task = server.request("GET", f"/api/{token}/task")
    big = json.dumps({"task": task["task"], "assignment": _full(task), "pad": "x" * 200_000}).encode()
    status, data = server.request("POST", f"/api/{token}/answer", raw=big)
    assert status == 413 and "error" in data
    # chunked, without a Content-Length: refused while reading
    conn = http.client.HTTPConnection("127.0.0.1", server.port, timeout=30)
    try:
        conn.putrequest("POST", f"/api/{token}/answer")
        conn.putheader("Content-Type", "application/json")
        conn.putheader("Transfer-Encoding", "chunked")
        conn.endheaders()
        for _ in range(20):
            chunk = b"x" * 1000
            conn.send(f"{len(chunk):x}\r\n".encode() + chunk + b"\r\n")
        conn.send(b"0\r\n\r\n")
        resp = conn.getresponse()
        assert resp.status == 413 and "error" in json.loads(resp.read())
    finally:
        conn.close()
    assert task["task"] not in _answers(study)


def test_200_concurrent_submissions(server: Server, study: Path) -> None:
    people = links(study)  # every participant has an open task (earlier tests answered at most one each)
    tasks = {}
    for p in people:
        status, t = server.request("GET", f"/api/{p['token']}/task")
        assert status == 200
        tasks[p["token"]] = t
    bodies = {tok: {"task": t["task"], "assignment": _full(t)} for tok, t in tasks.items()}
    # every answer twice, all at once: exactly one of each pair is stored
    jobs = [tok for tok in bodies for _ in range(2)]
    barrier = threading.Barrier(200)  # 200 requests in flight at once

    def post(tok: str) -> int:
        with contextlib.suppress(threading.BrokenBarrierError):
            barrier.wait(timeout=5)
        return server.request("POST", f"/api/{tok}/answer", bodies[tok])[0]

    with ThreadPoolExecutor(max_workers=200) as pool:
        statuses = list(pool.map(post, jobs))
    by_token: dict[str, list[int]] = {}
    for tok, st in zip(jobs, statuses, strict=True):
        by_token.setdefault(tok, []).append(st)
    assert len(by_token) == 200
    assert all(sorted(v) == [200, 409] for v in by_token.values()), statuses
    stored = _answers(study)
    for body in bodies.values():
        assert json.loads(stored[body["task"]]) == {"assignment": body["assignment"]}
    con = sqlite3.connect(study / "study.sqlite")
    try:
        n = con.execute("SELECT COUNT(*) FROM tasks WHERE answer IS NOT NULL").fetchone()[0]
    finally:
        con.close()
    assert n == len(stored)


def test_export_has_no_tokens(server: Server, study: Path, tmp_path: Path) -> None:
    assert run_main("study", "export", str(study), "--out", str(tmp_path / "ex"))[0] == 0
    text = (tmp_path / "ex" / "answers.csv").read_text() + (tmp_path / "ex" / "participants.csv").read_text()
    con = sqlite3.connect(study / "study.sqlite")
    try:
        stored = " ".join(a for (a,) in con.execute("SELECT answer FROM tasks WHERE answer IS NOT NULL"))
    finally:
        con.close()
    for p in links(study):
        assert p["token"] not in text and p["token"] not in stored
    rows = list(csv.DictReader((tmp_path / "ex" / "answers.csv").read_text().splitlines()))
    # P001 and P002 answered the practice world earlier, so their concurrent answers were scored worlds
    assert sorted(r["participant"] for r in rows) == ["P001", "P002"]
    for r in rows:
        assert r["agent"] == "" and r["world"].startswith("w") and float(r["seconds"]) >= 0
        assert int(r["static_makespan"]) >= int(r["optimal_makespan"]) and r["failed"] in ("0", "1")
        assert int(r["simulated_makespan"]) >= int(r["static_makespan"])
