"""Study commands end to end: kill -9 of a real server mid-study, import, report beside an experiment, errors."""

from __future__ import annotations

import csv
import http.client
import json
import sqlite3
import threading
from pathlib import Path

import numpy as np
import pytest

import goalassign as ga
from goalassign.solvers import assignment_cost
from goalassign.world import goal_index
from studyhelp import Server, links, run_main, serving


def _ok(*args: str) -> str:
    code, out, err = run_main(*args)
    assert code == 0, err
    return out


def _stored(study: Path) -> dict[int, dict]:
    con = sqlite3.connect(study / "study.sqlite")
    try:
        return {int(i): json.loads(a) for i, a in con.execute("SELECT id, answer FROM tasks WHERE answer IS NOT NULL")}
    finally:
        con.close()


def _full(task: dict) -> dict[str, str]:
    return {str(a): task["letters"][i] for i, a in enumerate(task["agents"])}


def test_kill_9_mid_study_loses_nothing(tmp_path: Path) -> None:
    study = tmp_path / "study"
    _ok("study", "create", "--preset", "paper", "--count", "4", "--participants", "30", "--out", str(study))
    people = links(study)
    accepted: dict[int, dict] = {}
    server = Server(study)
    try:
        # every participant answers the practice world and one scored world
        for p in people:
            for _ in range(2):
                _, task = server.request("GET", f"/api/{p['token']}/task")
                body = {"task": task["task"], "assignment": _full(task)}
                assert server.request("POST", f"/api/{p['token']}/answer", body)[0] == 200
                accepted[task["task"]] = {"assignment": body["assignment"]}
        # a burst of answers in flight while the server is killed
        results: list[tuple[int, dict, int]] = []

        def submit(p: dict[str, str]) -> None:
            try:
                _, task = server.request("GET", f"/api/{p['token']}/task")
                body = {"task": task["task"], "assignment": _full(task)}
                results.append((task["task"], body, server.request("POST", f"/api/{p['token']}/answer", body)[0]))
            except (OSError, http.client.HTTPException):
                pass  # the server died under this request (refused, reset, or a half-sent response)

        threads = [threading.Thread(target=submit, args=(p,)) for p in people]
        for t in threads[:15]:
            t.start()
        server.kill9()
        for t in threads[:15]:
            t.join(timeout=30)
        for tid, body, status in results:
            if status == 200:
                accepted[tid] = {"assignment": body["assignment"]}
    finally:
        server.stop()

    stored = _stored(study)
    for tid, answer in accepted.items():
        assert stored[tid] == answer  # everything acknowledged survived the kill

    with serving(study) as again:  # restart: participants continue where they stopped
        for p in people:
            status, task = again.request("GET", f"/api/{p['token']}/task")
            assert status == 200 and not task["practice"]
            assert task["task"] not in stored
            assert task["progress"]["done"] == sum(1 for tid in stored if tid in _tasks_of(study, p["participant"])) - 1
        body = {"task": task["task"], "assignment": _full(task)}
        assert again.request("POST", f"/api/{people[-1]['token']}/answer", body)[0] == 200
    assert len(_stored(study)) == len(stored) + 1


def _tasks_of(study: Path, pid: str) -> set[int]:
    con = sqlite3.connect(study / "study.sqlite")
    try:
        return {int(i) for (i,) in con.execute("SELECT id FROM tasks WHERE participant=?", (pid,))}
    finally:
        con.close()


def test_import_and_report_beside_an_experiment(tmp_path: Path) -> None:
    study = tmp_path / "study"
    _ok("study", "create", "--preset", "paper", "--count", "3", "--seed", "0", "--participants", "1",
        "--out", str(study))
    from goalassign.study.store import StudyStore

    with StudyStore(study) as st:
        worlds = st.worlds()
    # two imported participants (the reference's spreadsheet layout): one optimal, one identity assignment
    rows, expected = [], {}
    for wid, sc in worlds.items():
        d = ga.Distances(sc)
        opt = ga.optimal(d.matrix).as_dict()
        vals = []
        for pid, assignment in (("S1", {a: str(g) for a, g in opt.items()}),
                                ("S2", {str(i + 1): sc.goal_labels[i] for i in range(sc.k)})):
            rows += [{"participant": pid, "world": wid, "agent": a, "goal": g, "seconds": "12.5"}
                     for a, g in assignment.items()]
            goal_of = np.array([goal_index(assignment[str(i + 1)]) for i in range(sc.k)])
            vals.append(assignment_cost(d.matrix, goal_of)[0])
        expected[wid] = float(np.mean(vals))
    sheet = tmp_path / "answers.csv"
    with sheet.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=["participant", "world", "agent", "goal", "seconds"])
        w.writeheader()
        w.writerows(rows)
    code, out, _ = run_main("study", "import", str(sheet), "--study", str(study))
    assert code == 0 and "imported 6 assignment(s) of 2 new participant(s)" in out
    code, _, err = run_main("study", "import", str(sheet), "--study", str(study))
    assert code == 2 and err.startswith("error: ") and "already in the study" in err

    # an experiment on the same worlds, then the report over both
    exp = tmp_path / "e.yaml"
    exp.write_text(f"worlds: {{preset: paper, count: 3, seed: 0}}\nstrategies:\n"
                   f"  - {{name: Optimal, policy: optimal}}\n  - {{name: Greedy, policy: greedy}}\n"
                   f"out: {tmp_path / 'runs'}\n")
    _ok("run", str(exp), "--no-report", "--workers", "1", "--no-progress")
    _ok("report", str(tmp_path / "runs"), "--study", str(study), "--boot", "200")
    with (tmp_path / "runs" / "table.csv").open() as fh:
        table = {r["strategy"]: r for r in csv.DictReader(fh)}
    assert {"Optimal", "Greedy", "Human (planner)"} <= set(table)
    # table.csv rounds to 4 decimals
    assert float(table["Human (planner)"]["mean"]) == pytest.approx(np.mean(list(expected.values())), abs=1e-4)
    assert float(table["Human (planner)"]["gap"]) == pytest.approx(
        float(table["Human (planner)"]["mean"]) - float(table["Optimal"]["mean"]), abs=2e-4)
    md = (tmp_path / "runs" / "report.md").read_text()
    assert "Human (planner): 2 participant(s), mean decision time 12.5 s per task" in md

    _ok("study", "export", str(study), "--out", str(tmp_path / "ex"))
    exported = list(csv.DictReader((tmp_path / "ex" / "answers.csv").read_text().splitlines()))
    assert len(exported) == 6 and {r["source"] for r in exported} == {"import"}


@pytest.mark.parametrize("args, message", [
    (["--preset", "nope"], "unknown preset"),
    (["--participants", "2", "--condition", "a:bogus"], "unknown option 'bogus'"),
    (["--mode", "planner", "--condition", "a:declared"], "agent mode only"),
    (["--preset", "lifelong", "--count", "2"], "a study shows static worlds only"),
])
def test_create_errors_are_one_line(tmp_path: Path, args: list[str], message: str) -> None:
    code, _, err = run_main("study", "create", *args, "--out", str(tmp_path / "s"))
    assert code == 2 and message in err and err.count("\n") == 1
    assert not (tmp_path / "s" / "study.sqlite").exists()


def test_create_from_file_and_refuse_overwrite(tmp_path: Path) -> None:
    spec = tmp_path / "s.yaml"
    spec.write_text("mode: agent\nparticipants: 4\nteam_size: 2\nworlds: {preset: paper, count: 2, seed: 2}\n"
                    "conditions: [{name: a, distances: true}, {name: b, distances: false, others: declared}]\n")
    _ok("study", "create", str(spec), "--out", str(tmp_path / "st"))
    from goalassign.study.store import StudyStore

    with StudyStore(tmp_path / "st") as st:
        people = st.participants()
        tasks = st.tasks(scored_only=True)
        worlds = st.worlds()
    assert sorted(p["condition"] for p in people) == ["a", "a", "b", "b"]
    # each team of two covers every agent of every world exactly once
    for team in {p["team"] for p in people}:
        for wid, sc in worlds.items():
            agents = sorted(t.agent or 0 for t in tasks if t.team == team and t.world == wid)
            assert agents == list(range(1, sc.k + 1))
    code, _, err = run_main("study", "create", str(spec), "--out", str(tmp_path / "st"))
    assert code == 2 and "already holds a study" in err
    bad = tmp_path / "bad.yaml"
    bad.write_text("worlds: {preset: paper}\nparticipants: 0\n")
    code, _, err = run_main("study", "create", str(bad), "--out", str(tmp_path / "b"))
    assert code == 2 and "participants" in err


def test_agent_team_sees_declared_choices_and_scores_once_complete(tmp_path: Path) -> None:
    from starlette.testclient import TestClient

    from goalassign.study.app import build_app
    from goalassign.study.scoring import scored_episodes
    from goalassign.study.store import StudyStore

    spec = tmp_path / "s.yaml"
    spec.write_text("mode: agent\nparticipants: 2\npractice: false\nshuffle_worlds: false\n"
                    "worlds: {preset: paper, count: 1, seed: 4, overrides: {agents: [3, 3]}}\n"
                    "conditions: [{name: b, distances: false, others: declared}]\n")
    _ok("study", "create", str(spec), "--out", str(tmp_path / "st"))
    people = links(tmp_path / "st")
    with TestClient(build_app(tmp_path / "st")) as client:
        answered: dict[int, list[str]] = {}
        for _ in range(3):  # three agents, two participants: someone plays two of them
            for p in people:
                task = client.get(f"/api/{p['token']}/task").json()
                if task.get("done"):
                    continue
                assert "distances" not in task
                assert task["declared"] == {str(a): r[0] for a, r in answered.items() if a != task["agent"]}
                ranking = sorted(task["letters"], reverse=bool(task["agent"] % 2))
                assert client.post(f"/api/{p['token']}/answer", json={"task": task["task"], "ranking": ranking}).status_code == 200
                answered[task["agent"]] = ranking
        assert sorted(answered) == [1, 2, 3]
    with StudyStore(tmp_path / "st") as st:
        eps = scored_episodes(st)
    assert len(eps) == 1 and eps[0].label == "Human (agent, b)" and len(eps[0].participants) == 2
    # resolved by index: agent 1 gets its first choice, agent 2 its best remaining, agent 3 the last
    first = answered[1][0]
    second = next(g for g in answered[2] if g != first)
    assert eps[0].assignment["1"] == first and eps[0].assignment["2"] == second
