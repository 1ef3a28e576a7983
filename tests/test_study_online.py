"""Online studies through the API: join link and platform ids, consent, comprehension, 403/410/415,
idempotent submits under load, withdrawal, the long-format export with a fixed clock, 0600 files."""

from __future__ import annotations

import contextlib
import csv
import json
import sqlite3
import stat
import threading
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import pytest

from goalassign.study.app import SECURITY_HEADERS
from goalassign.study.config import parse_study
from goalassign.study.create import create_study
from studyhelp import Server, links, run_main, serving

CONSENT = "# Consent\n\nYou may stop **at any time**.\n\n- data kept 5 years\n- <script>alert(1)</script>\n"
QUESTIONS = [{"question": "Which agent gets its first choice?", "options": ["agent 1", "the nearest agent"],
              "answer": 0},
             {"question": "What is the score?", "options": ["total steps", "steps of the last agent"], "answer": 1}]


def online(tmp: Path, **over: Any) -> Path:
    """An online planner study: Prolific, consent, two questions, one attention world, codes."""
    (tmp / "consent.md").write_text(CONSENT)
    spec = {"title": "Online", "worlds": {"preset": "paper", "count": 2, "seed": 1}, "participants": 4,
            "platform": "prolific", "consent": "consent.md", "comprehension": QUESTIONS, "attention_worlds": 1,
            "completion": {"code": "C0DE123", "redirect": "https://app.prolific.com/submissions/complete?cc={code}"},
            "decline": {"code": "NOCONSENT"},
            "conditions": [{"name": "dist", "distances": True}, {"name": "blind", "distances": False}], **over}
    out = tmp / "study"
    create_study(parse_study(spec, tmp / "study.yaml"), out)
    return out


@pytest.fixture()
def client(tmp_path: Path) -> Iterator[Any]:
    from starlette.testclient import TestClient

    from goalassign.study.app import build_app

    with TestClient(build_app(online(tmp_path)), follow_redirects=False) as c:
        c.study = tmp_path / "study"  # type: ignore[attr-defined]
        yield c


def _join(client: Any, pid: str, **extra: str) -> str:
    link = (client.study / "join.txt").read_text().strip().rsplit("/", 1)[1]
    r = client.get(f"/join/{link}", params={"PROLIFIC_PID": pid, "STUDY_ID": "S1", "SESSION_ID": f"x{pid}", **extra})
    assert r.status_code == 303, r.text
    return str(r.headers["location"]).rsplit("/", 1)[1]


def _full(task: dict) -> dict[str, str]:
    return {str(a): task["letters"][i] for i, a in enumerate(task["agents"])}


def test_join_consent_comprehension_and_gates(client: Any) -> None:
    token = _join(client, "PP1")
    assert _join(client, "PP1") == token  # the same platform id: the same slot
    r = client.get(f"/api/{token}/task")
    assert r.status_code == 403 and r.json()["step"] == "consent"
    start = client.get(f"/api/{token}/start").json()
    assert "<strong>at any time</strong>" in start["consent"] and "<script>" not in start["consent"]
    assert start["consent_given"] is None and [q["options"] for q in start["comprehension"]][0][0] == "agent 1"
    assert "answer" not in json.dumps(start["comprehension"])  # the right options are never sent
    # POSTs take application/json only
    for path, body in (("consent", b'{"consent": true}'), ("answer", b'{"task": 1}'), ("comprehension", b"{}")):
        r = client.post(f"/api/{token}/{path}", content=body, headers={"Content-Type": "text/plain"})
        assert r.status_code == 415 and "application/json" in r.json()["error"]
        assert r.headers["x-content-type-options"] == "nosniff"
    assert client.post(f"/api/{token}/consent", json={"consent": "yes"}).status_code == 400
    assert client.post(f"/api/{token}/consent", json={"consent": True}).json() == {"consent": True}
    assert client.post(f"/api/{token}/consent", json={"consent": False}).status_code == 409  # the first stands
    r = client.get(f"/api/{token}/task")
    assert r.status_code == 403 and r.json()["step"] == "comprehension"
    assert client.post(f"/api/{token}/comprehension", json={"answers": [1, 1]}).json() == {"passed": False,
                                                                                         "attempts": 1}
    assert client.post(f"/api/{token}/comprehension", json={"answers": [0, 5]}).status_code == 400
    assert client.post(f"/api/{token}/comprehension", json={"answers": [0, 1]}).json() == {"passed": True,
                                                                                         "attempts": 2}
    task = client.get(f"/api/{token}/task").json()
    assert task["practice"] is True and task["trial"] == 0
    con = sqlite3.connect(client.study / "study.sqlite")
    try:
        pid, platform, consent, at, comp = con.execute(
            "SELECT platform_pid, platform, consent, consent_at, comprehension FROM participants "
            "WHERE platform_pid='PP1'").fetchone()
    finally:
        con.close()
    assert json.loads(platform) == {"PROLIFIC_PID": "PP1", "STUDY_ID": "S1", "SESSION_ID": "xPP1"}
    assert consent == 1 and at > 0 and [a["passed"] for a in json.loads(comp)] == [False, True]


def test_decline_shows_no_task_and_gives_the_code(client: Any) -> None:
    token = _join(client, "PP2")
    r = client.post(f"/api/{token}/consent", json={"consent": False})
    assert r.json() == {"consent": False, "declined": True, "decline_code": "NOCONSENT", "redirect": None}
    for _ in range(2):
        r = client.get(f"/api/{token}/task")
        assert r.status_code == 403 and r.json()["step"] == "declined" and "task" not in r.json()
    assert client.post(f"/api/{token}/answer", json={"task": 1, "assignment": {}}).status_code == 403
    assert client.get(f"/api/{token}/start").json()["decline_code"] == "NOCONSENT"


def test_join_link_errors_balance_and_410(client: Any) -> None:
    link = (client.study / "join.txt").read_text().strip().rsplit("/", 1)[1]
    assert client.get(f"/join/{link}").status_code == 400  # no PROLIFIC_PID: not opened from the platform
    assert client.get(f"/join/{link}x", params={"PROLIFIC_PID": "a"}).status_code == 404
    assert client.get(f"/join/{link}", params={"PROLIFIC_PID": "x" * 500}).status_code == 400
    tokens = [_join(client, f"Q{i}") for i in range(4)]
    assert len(set(tokens)) == 4
    con = sqlite3.connect(client.study / "study.sqlite")
    try:
        conds = [c for (c,) in con.execute("SELECT condition FROM participants WHERE claimed_at IS NOT NULL")]
    finally:
        con.close()
    assert sorted(conds) == ["blind", "blind", "dist", "dist"]  # balanced over conditions
    r = client.get(f"/join/{link}", params={"PROLIFIC_PID": "late"})
    assert r.status_code == 410 and b"full" in r.content
    assert r.headers["x-frame-options"] == "DENY" and "content-security-policy" in r.headers
    assert _join(client, "Q2") == tokens[2]  # a known id still gets its slot when the study is full


def test_every_response_has_the_security_headers(client: Any) -> None:
    for path in ("/static/nope.js", "/nope", "/static/study.js", "/p/nope", "/api/nope/task", "/"):
        r = client.get(path)
        for name, value in SECURITY_HEADERS.items():
            assert r.headers.get(name) == value, (path, name)
    assert client.get("/static/nope.js").status_code == 404


def _finish(client: Any, token: str) -> list[dict]:
    """Consent, pass the questions, answer every task (attention worlds right); the tasks seen."""
    client.post(f"/api/{token}/consent", json={"consent": True})
    client.post(f"/api/{token}/comprehension", json={"answers": [0, 1]})
    seen = []
    while True:
        task = client.get(f"/api/{token}/task").json()
        if task.get("done"):
            assert task["completion_code"] == "C0DE123"
            assert task["redirect"] == "https://app.prolific.com/submissions/complete?cc=C0DE123"
            return seen
        seen.append(task)
        r = client.post(f"/api/{token}/answer", json={"task": task["task"], "assignment": _full(task),
                                                       "client_ms": 1500})
        assert r.status_code == 200
        if task["practice"]:
            fb = r.json()["feedback"]
            assert fb["best"] <= fb["makespan"]


def test_withdraw_then_export(client: Any, tmp_path: Path) -> None:
    first, second = _join(client, "W1"), _join(client, "W2")
    _finish(client, first)
    _finish(client, second)
    ids = {p["token"]: p["participant"] for p in links(client.study)}
    con = sqlite3.connect(client.study / "study.sqlite")
    design = con.execute("SELECT condition, team, world_order, position FROM participants WHERE id=?",
                         (ids[first],)).fetchone()
    plan = con.execute("SELECT position, world, agent, practice, attention FROM tasks WHERE participant=? "
                       "ORDER BY position", (ids[first],)).fetchall()
    con.close()
    code, out, err = run_main("study", "withdraw", str(client.study), ids[first], "--reason", "asked by email")
    assert code == 0, err
    new = f"{ids[first]}-r1"
    assert out.strip().endswith(f"its slot is dealt again as {new}")
    code, _, err = run_main("study", "withdraw", str(client.study), "P999")
    assert code == 2 and err.count("\n") == 1 and "no participant 'P999'" in err
    code, _, err = run_main("study", "withdraw", str(client.study), ids[first])
    assert code == 2 and "already withdrawn" in err
    assert client.get(f"/api/{first}/task").status_code == 404  # the link no longer works
    assert run_main("study", "export", str(client.study), "--out", str(tmp_path / "ex"))[0] == 0
    answers = list(csv.DictReader((tmp_path / "ex" / "answers.csv").open()))
    people = list(csv.DictReader((tmp_path / "ex" / "participants.csv").open()))
    assert {r["participant"] for r in answers} == {ids[second]}
    assert ids[first] not in {p["participant"] for p in people}
    assert "W1" not in (tmp_path / "ex" / "answers.csv").read_text() + (tmp_path / "ex" / "participants.csv").read_text()
    con = sqlite3.connect(client.study / "study.sqlite")
    try:
        tomb = con.execute("SELECT participant, reason, withdrawn_at FROM withdrawals").fetchall()
        left = con.execute("SELECT COUNT(*) FROM tasks WHERE participant=?", (ids[first],)).fetchone()[0]
        pids = con.execute("SELECT platform_pid, platform, token FROM participants WHERE id=?", (ids[first],)).fetchone()
    finally:
        con.close()
    assert tomb[0][:2] == (ids[first], "asked by email") and tomb[0][2] > 0
    assert left == 0 and pids == (None, None, None)
    # the withdrawn slot's design is dealt again: the same condition, worlds and tasks, unanswered, unclaimed
    con = sqlite3.connect(client.study / "study.sqlite")
    try:
        again = con.execute("SELECT condition, team, world_order, position FROM participants WHERE id=?",
                            (new,)).fetchone()
        tasks = con.execute("SELECT position, world, agent, practice, attention FROM tasks WHERE participant=? "
                            "AND answer IS NULL ORDER BY position", (new,)).fetchall()
        token = con.execute("SELECT token FROM participants WHERE id=? AND claimed_at IS NULL", (new,)).fetchone()[0]
    finally:
        con.close()
    assert again == design and tasks == plan and token
    dealt = {_join(client, pid) for pid in ("W3", "W4", "W5")}  # 4 slots, 1 withdrawn and dealt again
    assert token in dealt and first not in dealt
    withdrawn_again = run_main("study", "withdraw", str(client.study), new, "--no-replace")
    assert withdrawn_again[0] == 0 and "dealt again" not in withdrawn_again[1]
    # scores: the attention world is flagged and never scored
    kinds = {r["world"]: r["kind"] for r in answers}
    assert kinds["attention-1"] == "attention" and list(kinds.values()).count("scored") == 2
    attention = next(r for r in answers if r["kind"] == "attention")
    assert attention["attention_passed"] in ("0", "1") and attention["static_makespan"] == ""


def test_timing_columns_with_a_fixed_clock(tmp_path: Path) -> None:
    from starlette.testclient import TestClient

    from goalassign.study.app import build_app

    study = online(tmp_path, participants=1, comprehension=[], consent=None, conditions=[{"name": "dist"}])
    now = [1_800_000_000.0]

    def clock() -> float:
        return now[0]

    token = links(study)[0]["token"]
    client_times = [2500, -5, 90_000_000, None]
    with TestClient(build_app(study, clock=clock)) as client:
        link = (study / "join.txt").read_text().strip().rsplit("/", 1)[1]
        assert client.get(f"/join/{link}", params={"PROLIFIC_PID": "T1", "STUDY_ID": "S9"},
                          follow_redirects=False).headers["location"] == f"/p/{token}"
        for i, ms in enumerate(client_times):
            now[0] = 1_800_000_000.0 + 100 * i
            task = client.get(f"/api/{token}/task").json()
            client.get(f"/api/{token}/task")  # a reload does not restart the clock
            now[0] += 12.25
            body = {"task": task["task"], "assignment": _full(task), **({} if ms is None else {"client_ms": ms})}
            assert client.post(f"/api/{token}/answer", json=body).status_code == 200
        assert client.get(f"/api/{token}/task").json()["done"] is True
    assert run_main("study", "export", str(study))[0] == 0
    rows = list(csv.DictReader((study / "export" / "answers.csv").open()))
    assert [int(r["trial"]) for r in rows] == [1, 2, 3]  # the practice world (trial 0) is left out
    for r in rows:
        i = int(r["trial"])
        base = 1_800_000_000 + 100 * i  # 2027-01-15T08:00:00Z
        assert r["shown_at"] == f"2027-01-15T08:{(100 * i) // 60:02d}:{(100 * i) % 60:02d}.000Z", (i, base)
        assert r["answered_at"] == f"2027-01-15T08:{(100 * i) // 60:02d}:{(100 * i) % 60 + 12:02d}.250Z"
        assert r["seconds"] == "12.250"
        assert r["platform_pid"] == "T1" and r["platform_study"] == "S9" and r["platform_session"] == ""
    flags = {int(r["trial"]): (r["client_ms"], r["client_time_flag"]) for r in rows}
    assert flags == {1: ("", "implausible"), 2: ("", "implausible"), 3: ("", "missing")}
    con = sqlite3.connect(study / "study.sqlite")
    try:
        practice = con.execute("SELECT client_ms, client_flag FROM tasks WHERE practice=1").fetchone()
    finally:
        con.close()
    assert practice == (2500.0, None)


def test_files_holding_tokens_are_0600(tmp_path: Path) -> None:
    study = online(tmp_path)
    with serving(study) as server:
        token = links(study)[0]["token"]
        assert server.request("GET", f"/api/{token}/start")[0] == 200
        for name in ("study.sqlite", "study.sqlite-wal", "participants.csv", "admin.txt", "join.txt"):
            assert stat.S_IMODE((study / name).stat().st_mode) == 0o600, name
    assert run_main("study", "export", str(study))[0] == 0
    assert stat.S_IMODE((study / "export" / "answers.csv").stat().st_mode) == 0o600


@pytest.fixture(scope="module")
def crowd(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Path, Server]]:
    out = tmp_path_factory.mktemp("crowd") / "study"
    create_study(parse_study({"worlds": {"preset": "paper", "count": 1, "seed": 2}, "participants": 200,
                              "practice": False}), out)
    with serving(out) as s:
        yield out, s


def test_idempotent_retries_under_200_concurrent_submits(crowd: tuple[Path, Server]) -> None:
    study, server = crowd
    people = links(study)
    bodies = {}
    for p in people:
        status, t = server.request("GET", f"/api/{p['token']}/task")
        assert status == 200
        bodies[p["token"]] = {"task": t["task"], "assignment": _full(t), "client_ms": 800}
    jobs = [tok for tok in bodies for _ in range(2)]  # the submit and its retry, at once
    barrier = threading.Barrier(200)

    def post(tok: str) -> tuple[int, Any]:
        with contextlib.suppress(threading.BrokenBarrierError):
            barrier.wait(timeout=5)
        return server.request("POST", f"/api/{tok}/answer", bodies[tok], headers={"Idempotency-Key": f"k-{tok}"})

    with ThreadPoolExecutor(max_workers=200) as pool:
        results = list(pool.map(post, jobs))
    by_token: dict[str, list[tuple[int, bool]]] = {}
    for tok, (status, data) in zip(jobs, results, strict=True):
        by_token.setdefault(tok, []).append((status, bool(data.get("replayed"))))
    assert all(sorted(v) == [(200, False), (200, True)] for v in by_token.values()), by_token
    # a later retry with the same key is still 200; another key, or another answer, is 409
    tok = people[0]["token"]
    assert server.request("POST", f"/api/{tok}/answer", bodies[tok], headers={"Idempotency-Key": f"k-{tok}"})[0] == 200
    assert server.request("POST", f"/api/{tok}/answer", bodies[tok], headers={"Idempotency-Key": "other"})[0] == 409
    changed = {**bodies[tok], "assignment": dict(zip(bodies[tok]["assignment"],
                                                     reversed(list(bodies[tok]["assignment"].values())), strict=True))}
    assert server.request("POST", f"/api/{tok}/answer", changed, headers={"Idempotency-Key": f"k-{tok}"})[0] == 409
    con = sqlite3.connect(study / "study.sqlite")
    try:
        rows = con.execute("SELECT answer, answer_key FROM tasks WHERE answer IS NOT NULL").fetchall()
    finally:
        con.close()
    assert len(rows) == 200 and len({k for _, k in rows}) == 200  # stored once each, under its key
    assert {json.loads(a)["assignment"] == bodies[tok]["assignment"] for a, k in rows if k == f"k-{tok}"} == {True}


def test_join_without_a_platform_keeps_a_browser_on_its_slot(tmp_path: Path) -> None:
    from starlette.testclient import TestClient

    from goalassign.study.app import build_app

    study = online(tmp_path, platform="none", consent=None, comprehension=[], participants=3)
    link = (study / "join.txt").read_text().strip().rsplit("/", 1)[1]
    app = build_app(study)
    with TestClient(app, follow_redirects=False) as one, TestClient(app, follow_redirects=False) as two:
        first = one.get(f"/join/{link}").headers["location"]
        assert one.get(f"/join/{link}").headers["location"] == first  # a reload keeps the slot
        assert two.get(f"/join/{link}").headers["location"] != first  # another browser gets another
        assert one.get(f"/join/{link}").headers["set-cookie"].lower().count("httponly") == 1


@pytest.mark.parametrize("extra, message", [
    ("completion: {code: C1, redirect: 'javascript:alert(1)'}", "completion.redirect"),
    ("completion: {code: 'bad code!'}", "completion.code"),
    ("platform: qualtrics", "platform"),
    ("consent: missing.md", "missing.md"),
    ("comprehension: [{question: Q, options: [a, b], answer: 2}]", "answer: 2 is not an option index"),
    ("comprehension: [{question: Q, options: [a]}]", "comprehension.0"),
    ("attention_worlds: 99", "attention_worlds"),
    ("platform_params: {pid: 'has space'}", "platform_params.pid"),
])
def test_online_keys_are_checked_in_one_line(tmp_path: Path, extra: str, message: str) -> None:
    spec = tmp_path / "s.yaml"
    spec.write_text(f"worlds: {{preset: paper, count: 1}}\n{extra}\n")
    code, _, err = run_main("study", "create", str(spec), "--out", str(tmp_path / "s"))
    assert code == 2 and message in err and err.count("\n") == 1, err
    assert not (tmp_path / "s" / "study.sqlite").exists()


def test_consent_markdown_is_escaped() -> None:
    from goalassign.study.pages import markdown_html

    out = markdown_html("## Hi <b>x</b>\n\n[ok](https://a.example/p) [bad](javascript:alert(1)) *em* **b**\n\n"
                        "1. one\n2. two\n")
    assert "<h3>Hi &lt;b&gt;x&lt;/b&gt;</h3>" in out
    assert '<a href="https://a.example/p" rel="noopener noreferrer">ok</a>' in out and "javascript:alert" in out
    assert 'href="javascript' not in out and "<em>em</em>" in out and "<strong>b</strong>" in out
    assert "<ol><li>one</li><li>two</li></ol>" in out


def test_an_mturk_preview_gets_a_preview_page_and_no_slot(tmp_path: Path) -> None:
    """Mechanical Turk previews a task with assignmentId=ASSIGNMENT_ID_NOT_AVAILABLE and no workerId: a 200
    preview page (no slot dealt); the accepted assignment then joins as usual."""
    from starlette.testclient import TestClient

    from goalassign.study.app import build_app

    out = online(tmp_path, platform="mturk", completion={"code": "C0DE123"})
    link = (out / "join.txt").read_text().strip().rsplit("/", 1)[1]
    with TestClient(build_app(out), follow_redirects=False) as c:
        r = c.get(f"/join/{link}", params={"assignmentId": "ASSIGNMENT_ID_NOT_AVAILABLE", "hitId": "H1"})
        assert r.status_code == 200 and "preview" in r.text.lower() and "location" not in r.headers
        assert r.headers["x-content-type-options"] == "nosniff"
        assert c.get(f"/join/{link}", params={"hitId": "H1", "assignmentId": "A1"}).status_code == 400  # no workerId
        r = c.get(f"/join/{link}", params={"workerId": "W1", "hitId": "H1", "assignmentId": "A1"})
        assert r.status_code == 303
        # the preview took no place: the accepted worker got the first slot a join deals
        again = c.get(f"/join/{link}", params={"workerId": "W1", "hitId": "H1", "assignmentId": "A1"})
        assert again.headers["location"] == r.headers["location"]
