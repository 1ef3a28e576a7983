"""Online studies in a real headless Chromium (Selenium, Debian's chromium-driver): the Prolific flow
from the join link to the completion redirect, a decline, a refresh mid-task, a server killed before
Submit, and agent mode with the ringed agent.

With GOALASSIGN_UPDATE_DOCS=1 the screenshots of the new pages go to docs/ (docs/study.md shows
them); otherwise they stay in the test's temporary folder.
"""

from __future__ import annotations

import io
import json
import os
import sqlite3
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from studyhelp import (
    chrome,
    chrome_binaries,
    free_port,
    links,
    run_main,
    serving,
    visible,
    wait_for,
)

DOCS = Path(__file__).resolve().parents[1] / "docs"
UPDATE_DOCS = os.environ.get("GOALASSIGN_UPDATE_DOCS") == "1"


@pytest.fixture(scope="module")
def driver(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Any]:
    if chrome_binaries() is None:
        pytest.skip("chromium and chromedriver are not installed (apt-get install chromium chromium-driver)")
    with chrome(tmp_path_factory.mktemp("chrome-profile")) as drv:
        yield drv


def _shot(drv: Any, tmp: Path, name: str) -> None:
    path = (DOCS if UPDATE_DOCS else tmp) / name
    drv.save_screenshot(str(path))
    assert path.read_bytes()[:4] == b"\x89PNG"


def _rows(study: Path, sql: str, args: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    con = sqlite3.connect(study / "study.sqlite")
    try:
        return con.execute(sql, args).fetchall()
    finally:
        con.close()


def _task_on_page(drv: Any, previous: str | None) -> str:
    """Wait until the work screen shows a task other than ``previous``; its id."""
    def ready(d: Any) -> Any:
        shown = d.find_element("id", "work").is_displayed() and d.execute_script(
            "return document.getElementById('grid').complete && document.body.dataset.task")
        return shown if shown and shown != previous else False

    return str(wait_for(drv, ready))


def _click_letters(drv: Any, letters: list[str]) -> None:
    for letter in letters:
        drv.find_element("css selector", f'#letters button[data-letter="{letter}"]').click()


def _order(drv: Any) -> list[str]:
    return drv.execute_script(
        "return Array.from(document.querySelectorAll('#order li')).map(li => li.dataset.letter || '')")


def _task(study: Path, task_id: str) -> tuple[str, int | None, int, dict[str, Any]]:
    """(world, agent, trial, scenario dict) of a task."""
    world, agent, trial, scenario = _rows(
        study, "SELECT t.world, t.agent, t.position, w.scenario FROM tasks t JOIN worlds w ON w.world=t.world "
        "WHERE t.id=?", (int(task_id),))[0]
    return world, agent, trial, json.loads(scenario)


@pytest.fixture(scope="module")
def prolific(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, int]:
    tmp = tmp_path_factory.mktemp("prolific")
    (tmp / "consent.md").write_text("# Taking part\n\nThis study takes about **ten minutes**. You may stop at any "
                                    "time.\n\n- Your answers are stored without your name.\n- You can ask us to "
                                    "delete them.\n")
    port = free_port()
    (tmp / "study.yaml").write_text(f"""title: Goal assignment (online)
platform: prolific
participants: 2
worlds: {{preset: paper, count: 2, seed: 4, overrides: {{agents: [3, 3]}}}}
consent: consent.md
comprehension:
  - {{question: "Which agent gets its first choice?", options: ["agent 1", "the nearest agent"], answer: 0}}
attention_worlds: 1
completion: {{code: C0DE123, redirect: "http://127.0.0.1:{port}/?cc={{code}}"}}
decline: {{code: NOCONSENT}}
""")
    study = tmp / "study"
    assert run_main("study", "create", str(tmp / "study.yaml"), "--out", str(study))[0] == 0
    return study, port


def test_prolific_flow_and_decline(driver: Any, prolific: tuple[Path, int], tmp_path: Path) -> None:
    study, port = prolific
    join = (study / "join.txt").read_text().strip().replace("http://127.0.0.1:8765", f"http://127.0.0.1:{port}")
    with serving(study, port) as server:
        driver.get(join + "?PROLIFIC_PID=PX1&STUDY_ID=ST1&SESSION_ID=SE1")
        assert "/p/" in driver.current_url
        assert "ten minutes" in visible(driver, "consent-text").text
        _shot(driver, tmp_path, "study-consent.png")
        driver.find_element("id", "consent-yes").click()
        visible(driver, "start").click()
        # a wrong comprehension answer shows the instructions again
        visible(driver, "quiz-form")
        driver.find_element("css selector", 'input[name="q0"][value="1"]').click()
        _shot(driver, tmp_path, "study-comprehension.png")
        driver.find_element("id", "quiz-submit").click()
        assert "not right" in visible(driver, "intro-again").text
        driver.find_element("id", "start").click()
        visible(driver, "quiz-form")
        driver.find_element("css selector", 'input[name="q0"][value="0"]').click()
        driver.find_element("id", "quiz-submit").click()

        previous, titles, refreshed = None, [], False
        while True:
            tid = _task_on_page(driver, previous)
            world, _agent, _trial, sc = _task(study, tid)
            titles.append(driver.find_element("id", "task-title").text)
            k = len(sc["agents"])
            letters = [chr(65 + i) for i in range(k)]
            if "correct" in sc.get("meta", {}):  # the attention world: its one best answer
                letters = [sc["meta"]["correct"][str(i + 1)] for i in range(k)]
            if world != "practice" and not refreshed:  # a half-typed answer survives a reload
                _click_letters(driver, letters[:1])
                driver.refresh()
                visible(driver, "start").click()
                assert _task_on_page(driver, None) == tid
                assert _order(driver) == [letters[0], "", ""]
                _click_letters(driver, letters[1:])
                refreshed = True
            else:
                _click_letters(driver, letters)
            driver.find_element("id", "submit").click()
            previous = tid
            if world == "practice":
                text = visible(driver, "feedback-text").text
                assert "Best possible in this world" in text
                _shot(driver, tmp_path, "study-practice-feedback.png")
                driver.find_element("id", "feedback-next").click()
            if len(titles) == 4:
                break
        assert titles[0].startswith("Practice world")
        assert sorted(t.split(",")[0] for t in titles[1:]) == ["World 1 of 3", "World 2 of 3", "World 3 of 3"]
        assert "C0DE123" in visible(driver, "completion-code").text
        _shot(driver, tmp_path, "study-done.png")
        wait_for(driver, lambda d: d.current_url.startswith(f"http://127.0.0.1:{port}/?cc=C0DE123"))

        # a second participant declines: the decline code, and never a task
        driver.get(join + "?PROLIFIC_PID=PX2&STUDY_ID=ST1&SESSION_ID=SE2")
        visible(driver, "consent-no").click()
        assert "NOCONSENT" in visible(driver, "decline-code").text
        _shot(driver, tmp_path, "study-declined.png")
        token = driver.current_url.rsplit("/", 1)[1]
        status, data = server.request("GET", f"/api/{token}/task")
        assert status == 403 and data["step"] == "declined"
        # the study is now full
        status, page = server.request("GET", join.split(str(port), 1)[1] + "?PROLIFIC_PID=PX3")
        assert status == 410 and b"full" in page
        driver.get(join + "?PROLIFIC_PID=PX3")
        _shot(driver, tmp_path, "study-full.png")

    (first,) = _rows(study, "SELECT id, platform FROM participants WHERE platform_pid='PX1'")
    assert json.loads(first[1]) == {"PROLIFIC_PID": "PX1", "STUDY_ID": "ST1", "SESSION_ID": "SE1"}
    answered = _rows(study, "SELECT client_ms, client_flag, answer_key FROM tasks WHERE participant=?", (first[0],))
    assert len(answered) == 4 and all(ms is not None and ms >= 0 and flag is None and key
                                      for ms, flag, key in answered)
    assert _rows(study, "SELECT COUNT(*) FROM tasks t JOIN participants p ON p.id=t.participant "
                        "WHERE p.platform_pid='PX2' AND t.shown_at IS NOT NULL") == [(0,)]
    assert run_main("study", "export", str(study))[0] == 0
    rows = (study / "export" / "answers.csv").read_text().splitlines()
    attention = [r for r in rows if ",attention," in r]
    assert len(attention) == 1 and ",attention,1," in attention[0] and "PX1,ST1,SE1" in attention[0]


def test_server_killed_before_submit(driver: Any, tmp_path: Path) -> None:
    study = tmp_path / "study"
    assert run_main("study", "create", "--preset", "paper", "--count", "1", "--seed", "6", "--participants", "1",
                    "--no-practice", "--out", str(study))[0] == 0
    token = links(study)[0]["token"]
    port = free_port()
    with serving(study, port) as server:
        driver.get(server.base + f"/p/{token}")
        visible(driver, "start").click()
        tid = _task_on_page(driver, None)
        k = len(_task(study, tid)[3]["agents"])
        _click_letters(driver, [chr(65 + i) for i in range(k)])
        server.kill9()
    driver.find_element("id", "submit").click()
    error = visible(driver, "submit-error")
    assert "NOT saved" in error.text and "Retry" in error.text
    assert not driver.find_element("id", "done").is_displayed()
    _shot(driver, tmp_path, "study-submit-error.png")
    assert _rows(study, "SELECT COUNT(*) FROM tasks WHERE answer IS NOT NULL") == [(0,)]
    with serving(study, port):
        driver.find_element("id", "retry-submit").click()
        visible(driver, "done")
    stored = _rows(study, "SELECT answer, answer_key FROM tasks WHERE answer IS NOT NULL")
    assert len(stored) == 1 and stored[0][1]
    assert json.loads(stored[0][0]) == {"assignment": {str(i + 1): chr(65 + i) for i in range(k)}}


def test_agent_mode_rings_the_own_agent(driver: Any, tmp_path: Path) -> None:
    import matplotlib.image as mpimg

    from goalassign.study.pages import RING_COLOUR

    spec = tmp_path / "agent.yaml"
    spec.write_text("title: Agent mode\nmode: agent\nparticipants: 1\nagents_per_participant: all\npractice: false\n"
                    "worlds: {preset: paper, count: 2, seed: 3, overrides: {agents: [3, 3]}}\n")
    study = tmp_path / "study"
    assert run_main("study", "create", str(spec), "--out", str(study))[0] == 0
    token = links(study)[0]["token"]
    ring = np.array([int(RING_COLOUR[i:i + 2], 16) / 255 for i in (1, 3, 5)])
    with serving(study) as server:
        driver.get(server.base + f"/p/{token}")
        visible(driver, "start").click()
        previous, titles = None, []
        for n in range(6):
            tid = _task_on_page(driver, previous)
            world, agent, _trial, sc = _task(study, tid)
            titles.append(driver.find_element("id", "task-title").text)
            status, png = server.request("GET", f"/api/{token}/image/{tid}")
            pixels = mpimg.imread(io.BytesIO(png), format="png")[..., :3]
            near = np.abs(pixels - ring).max(axis=2) < 0.08
            size = sc["size"]
            r, c = sc["agents"][agent - 1]
            ys, xs = np.nonzero(near)
            assert status == 200 and len(ys) > 50  # the ring is drawn ...
            cell = pixels.shape[0] / size  # ... around this agent's cell (row 0 at the bottom)
            assert abs(xs.mean() / cell - (c + 0.5)) < 0.6 and abs((pixels.shape[0] - ys.mean()) / cell - (r + 0.5)) < 0.6
            if n == 1:
                _shot(driver, tmp_path, "study-agent.png")
            _click_letters(driver, [chr(65 + i) for i in range(len(sc["agents"]))])
            driver.find_element("id", "submit").click()
            previous = tid
        visible(driver, "done")
    base = mpimg.imread(str(study / "images" / "w00000.png"))[..., :3]
    assert not (np.abs(base - ring).max(axis=2) < 0.08).any()  # the plain image has no ring
    worlds = [t.split(",")[0] for t in titles]
    agents = [t.split(",")[1].split(":")[0].strip() for t in titles]
    assert worlds == ["World 1 of 2"] * 3 + ["World 2 of 2"] * 3
    assert agents == ["agent 1 of 3", "agent 2 of 3", "agent 3 of 3"] * 2
