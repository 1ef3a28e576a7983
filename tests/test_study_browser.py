"""A real headless Chromium completes studies on the participant page, by clicking and by keyboard.

Selenium drives Debian's chromium through chromium-driver (installed by
scripts/install.sh --test as root). The stored answers must equal what was
entered, and `goalassign report STUDY` must show the Human row with the right mean.
"""

from __future__ import annotations

import csv
import os
import sqlite3
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import goalassign as ga
from goalassign.solvers import assignment_cost
from goalassign.world import Scenario, goal_index
from studyhelp import chrome, chrome_binaries, links, run_main, serving, visible, wait_for

DOCS = Path(__file__).resolve().parents[1] / "docs"
#: Set to 1 to refresh the docs' screenshot (docs/study-participant.png); otherwise it goes to the test's folder,
#: so that running the tests never changes a tracked file.
UPDATE_DOCS = os.environ.get("GOALASSIGN_UPDATE_DOCS") == "1"


@pytest.fixture(scope="module")
def driver(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Any]:
    if chrome_binaries() is None:
        pytest.skip("chromium and chromedriver are not installed (apt-get install chromium chromium-driver)")
    with chrome(tmp_path_factory.mktemp("chrome-profile")) as drv:
        yield drv


def _peek(server: Any, token: str) -> dict[str, Any]:
    status, data = server.request("GET", f"/api/{token}/task?peek=1")
    assert status == 200
    return data


def _wait_task(drv: Any, server: Any, token: str, previous: int | None) -> dict[str, Any]:
    """Wait until the page shows a task other than ``previous`` (or the done screen); its JSON.
    The practice world's feedback screen is passed with its Continue button."""
    def ready(d: Any) -> Any:
        if d.find_element("id", "feedback").is_displayed():  # after the practice world: its feedback, then on
            d.find_element("id", "feedback-next").click()
            return False
        data = _peek(server, token)
        if data.get("done"):
            return data if d.find_element("id", "done").is_displayed() else False
        shown = d.find_element("id", "work").is_displayed() and d.execute_script(
            "return document.getElementById('grid').complete && document.body.dataset.task")
        return data if shown == str(data["task"]) and data["task"] != previous else False

    return wait_for(drv, ready)


def _order_on_page(drv: Any) -> list[str]:
    return drv.execute_script(
        "return Array.from(document.querySelectorAll('#order li')).map(li => li.dataset.letter || '')")


def _start(drv: Any, url: str) -> None:
    drv.get(url)
    visible(drv, "start").click()


def _answer_by_clicking(drv: Any, letters: list[str]) -> None:
    from selenium.webdriver.common.by import By

    for letter in letters:
        drv.find_element(By.CSS_SELECTOR, f'#letters button[data-letter="{letter}"]').click()
    assert _order_on_page(drv) == letters
    drv.find_element(By.ID, "submit").click()


def _answer_by_keyboard(drv: Any, letters: list[str]) -> None:
    """Type the answer with the first two letters swapped, fix the order with Tab + Enter on the
    first item's down button, Tab to Submit and press Enter."""
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.keys import Keys

    active = lambda: drv.switch_to.active_element.get_attribute("id")  # noqa: E731
    assert active() == "typed"  # the page focuses the input for keyboard users
    keys = ActionChains(drv)
    typed = [letters[1], letters[0], *letters[2:]] if len(letters) > 1 else letters
    keys.send_keys(typed[0]).perform()
    if len(letters) > 1:
        assert drv.find_element("id", "submit").get_attribute("disabled") is not None  # incomplete: no submit
    ActionChains(drv).send_keys("".join(typed[1:])).perform()
    assert _order_on_page(drv) == typed
    if len(letters) > 1:
        ActionChains(drv).send_keys(Keys.TAB).perform()  # letter buttons are all used (disabled): first item's "down"
        assert drv.switch_to.active_element.get_attribute("class") == "down"
        ActionChains(drv).send_keys(Keys.ENTER).perform()
        assert _order_on_page(drv) == letters
    for _ in range(4 * len(letters) + 6):
        if active() == "submit":
            break
        ActionChains(drv).send_keys(Keys.TAB).perform()
    assert active() == "submit"
    ActionChains(drv).send_keys(Keys.ENTER).perform()


def _stored(study: Path) -> dict[tuple[str, str, int | None], Any]:
    import json

    con = sqlite3.connect(study / "study.sqlite")
    try:
        rows = con.execute("SELECT participant, world, agent, answer, seconds FROM tasks "
                           "WHERE answer IS NOT NULL AND practice=0").fetchall()
    finally:
        con.close()
    for r in rows:
        assert r[4] is not None and r[4] >= 0  # decision time recorded
    return {(p, w, a): json.loads(ans) for p, w, a, ans, _ in rows}


def _scenario(study: Path, wid: str) -> Scenario:
    from goalassign.study.store import StudyStore

    with StudyStore(study) as st:
        return st.worlds()[wid]


def test_planner_study_by_click_and_keyboard(driver: Any, tmp_path: Path) -> None:
    study = tmp_path / "study"
    assert run_main("study", "create", "--preset", "paper", "--count", "3", "--seed", "5", "--participants", "2",
                    "--mode", "planner", "--title", "Browser test study", "--out", str(study))[0] == 0
    people = links(study)
    entered: dict[tuple[str, str], list[str]] = {}
    with serving(study) as server:
        for n, person in enumerate(people):
            token = person["token"]
            url = server.base + f"/p/{token}"
            _start(driver, url)
            previous = None
            while True:
                task = _wait_task(driver, server, token, previous)
                if task.get("done"):
                    break
                sc = _scenario(study, task["world"]) if not task["practice"] else None
                if sc is not None and n == 0:
                    letters = ga.optimal(ga.Distances(sc).matrix).as_dict()
                    answer = [str(letters[str(i + 1)]) for i in range(sc.k)]
                else:
                    answer = list(task["letters"])  # agent i -> the i-th goal
                if n == 0 and task["progress"]["done"] == 1 and not task["practice"]:
                    for letter in answer[:2]:  # a half-entered answer, for the docs
                        driver.find_element("css selector", f'#letters button[data-letter="{letter}"]').click()
                    shot = (DOCS if UPDATE_DOCS else tmp_path) / "study-participant.png"
                    driver.save_screenshot(str(shot))
                    assert shot.read_bytes()[:4] == b"\x89PNG"
                if n == 0:
                    _answer_by_clicking(driver, answer)
                else:
                    if task["practice"]:  # the phone-sized viewport: nothing wider than the screen
                        driver.set_window_size(390, 844)
                        assert driver.execute_script(
                            "return document.documentElement.scrollWidth <= window.innerWidth + 1")
                        driver.set_window_size(1280, 800)
                    _answer_by_keyboard(driver, answer)
                if not task["practice"]:
                    entered[(person["participant"], task["world"])] = answer
                previous = task["task"]
                if n == 0 and len(entered) == 1:  # reload mid-study: the page resumes at the next task
                    wait_for(driver, lambda d, t=task, tok=token: _peek(server, tok).get("task") != t["task"])
                    driver.get(url)
                    assert "Welcome back" in visible(driver, "intro-resume").text
                    driver.find_element("id", "start").click()
            # a reload after the end still shows the end (resume)
            driver.get(url)
            visible(driver, "done")

    stored = _stored(study)
    assert len(entered) == 6 and len(stored) == 6
    for (pid, wid), answer in entered.items():
        assert stored[(pid, wid, None)] == {"assignment": {str(i + 1): g for i, g in enumerate(answer)}}

    # expected Human mean: per world, the mean static makespan of the two assignments; then over worlds
    per_world: dict[str, list[int]] = {}
    for (_pid, wid), answer in entered.items():
        sc = _scenario(study, wid)
        mk, _ = assignment_cost(ga.Distances(sc).matrix, np.array([goal_index(g) for g in answer]))
        assert mk is not None
        per_world.setdefault(wid, []).append(mk)
    expected = float(np.mean([np.mean(v) for v in per_world.values()]))

    assert run_main("report", str(study), "--boot", "200")[0] == 0
    with (study / "table.csv").open() as fh:
        table = {r["strategy"]: r for r in csv.DictReader(fh)}
    assert {"Optimal", "Greedy", "Random", "Human (planner)"} <= set(table)
    human = table["Human (planner)"]
    assert float(human["mean"]) == pytest.approx(expected)
    assert human["participants"] == "2" and int(human["worlds"]) == 3 and int(human["episodes"]) == 6
    # participant 1 entered the optimal assignments: the Human row's gap is half of participant 2's gap
    opt = float(table["Optimal"]["mean"])
    assert float(human["gap"]) == pytest.approx(expected - opt)
    assert "Human (planner)" in (study / "report.html").read_text()


def test_agent_study_by_keyboard(driver: Any, tmp_path: Path) -> None:
    spec = tmp_path / "agent.yaml"
    spec.write_text("title: Agent mode test\nmode: agent\nparticipants: 1\nagents_per_participant: all\n"
                    "worlds: {preset: paper, count: 2, seed: 3, overrides: {agents: [2, 3]}}\n"
                    "conditions: [{name: dist, distances: true}]\n")
    study = tmp_path / "astudy"
    assert run_main("study", "create", str(spec), "--no-practice", "--out", str(study))[0] == 0
    person = links(study)[0]
    rankings: dict[tuple[str, int], list[str]] = {}
    with serving(study) as server:
        _start(driver, server.base + f"/p/{person['token']}")
        previous = None
        while True:
            task = _wait_task(driver, server, person["token"], previous)
            if task.get("done"):
                break
            assert task["mode"] == "agent" and "distances" in task
            me = driver.find_element("id", "me").text
            assert f"You are agent {task['agent']}" in me
            ranking = list(reversed(task["letters"]))
            _answer_by_keyboard(driver, ranking)
            rankings[(task["world"], task["agent"])] = ranking
            previous = task["task"]
    stored = _stored(study)
    assert {(w, a): v["ranking"] for (_p, w, a), v in stored.items()} == rankings

    # each world: rankings resolved by agent index, walked by the reference simulation
    from goalassign.execution import run_episode
    from goalassign.policies.base import Policy, Ranking

    class Fixed(Policy):
        def __init__(self, r: dict[int, list[int]]) -> None:
            super().__init__()
            self.r = r

        def rank(self, view: Any) -> Ranking:
            return Ranking([g for g in self.r[view.index] if g in view.remaining])

    makespans = []
    for wid in sorted({w for w, _ in rankings}):
        sc = _scenario(study, wid)
        r = {a - 1: [goal_index(x) for x in rankings[(wid, a)]] for a in range(1, sc.k + 1)}
        makespans.append(run_episode(sc, Fixed(r), execution="reference", ranking="once").makespan)
    assert run_main("report", str(study), "--boot", "200")[0] == 0
    with (study / "table.csv").open() as fh:
        table = {r["strategy"]: r for r in csv.DictReader(fh)}
    assert float(table["Human (agent, dist)"]["mean"]) == pytest.approx(float(np.mean(makespans)))
