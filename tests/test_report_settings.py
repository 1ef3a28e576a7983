"""The report groups rows by setting (issue 10): sections, the setting column, setting-specific columns,
the figures of view radius, negotiation rounds and service time, and messages in replays.

Real stores: small experiments run by ``run_experiment`` (paper worlds, greedy under view radii and
negotiation), plus a store written episode by episode for the dynamic-world stats, whose numbers are
checked by hand.
"""

from __future__ import annotations

import csv
import html as htmllib
import json
import re
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from goalassign.experiment import Store, run_experiment
from goalassign.records import EpisodeRecord, StepRecord
from goalassign.report import (
    FIG_BY_AGENTS,
    FIG_DISTRIBUTION,
    FIG_ROUNDS,
    FIG_SERVICE,
    FIG_VIEW_RADIUS,
    Setting,
    setting_of,
    write_report,
)
from goalassign.spec import StrategySpec
from goalassign.stats import bootstrap_ci
from goalassign.world import goal_label
from storehelp import episode_record, open_run

PNG = b"\x89PNG\r\n\x1a\n"

ROWS = {  # name -> (options, expected setting key)
    "Optimal": ("{policy: optimal}", "paper"),
    "Greedy": ("{policy: greedy, ranking: every-step}", "paper"),
    "Random": ("{policy: random}", "paper"),
    "Greedy, view radius 5": ("{policy: greedy, view_radius: 5}", "view_radius=5"),
    "Greedy, view radius 3, goals known": ("{policy: greedy, view_radius: 3, goals_known: true}",
                                           "view_radius=3;goals_known"),
    "Greedy, view radius 3": ("{policy: greedy, view_radius: 3}", "view_radius=3"),
    "Greedy, negotiate 1 round": ("{policy: greedy, protocol: negotiate, rounds: 1}", "rounds=1"),
    "Greedy, negotiate 2 rounds": ("{policy: greedy, protocol: negotiate, rounds: 2}", "rounds=2"),
}


def _run(tmp: Path, rows: dict[str, tuple[str, str]], worlds: int = 10) -> Path:
    lines = "\n".join(f'  - {{name: "{name}", {opts[1:-1]}}}' for name, (opts, _) in rows.items())
    exp = tmp / "e.yaml"
    exp.write_text(f"""
title: Settings test
worlds: {{preset: paper, count: {worlds}, seed: 0}}
record_steps: all
strategies:
{lines}
out: {tmp / "out"}
""")
    run_experiment(exp, workers=1, progress=False, report=False, log=lambda _m: None)
    return tmp / "out"


@pytest.fixture(scope="module")
def beyond(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    out = _run(tmp_path_factory.mktemp("beyond"), ROWS)
    return out, write_report(out, n_boot=500)


def _table(path: Path) -> list[dict[str, str]]:
    with path.open() as fh:
        return list(csv.DictReader(fh))


def _md_sections(md: str) -> dict[str, list[list[str]]]:
    """Section title -> the table rows (cells) under it."""
    out: dict[str, list[list[str]]] = {}
    title = None
    for line in md.splitlines():
        if line.startswith("## "):
            title = line[3:]
            out[title] = []
        elif title is not None and line.startswith("| ") and not line.startswith("| Strategy |"):
            out[title].append([c.strip() for c in line.strip("|").split(" | ")])
    return out


def test_setting_of_specs() -> None:
    assert setting_of(StrategySpec(policy="greedy")) == Setting()
    assert setting_of(StrategySpec(policy="greedy")).paper
    assert setting_of(StrategySpec(policy="optimal", protocol="two-round")).paper  # the paper's own variant
    vr = setting_of(StrategySpec(policy="greedy", view_radius=4, goals_known=True))
    assert (vr.view_radius, vr.goals_known, vr.key()) == (4, True, "view_radius=4;goals_known")
    neg = setting_of(StrategySpec(policy="random", protocol="negotiate"))
    assert neg.rounds == 1 and neg.key() == "rounds=1" and not neg.paper  # default rounds resolved
    both = setting_of(StrategySpec(policy="greedy", view_radius=2, protocol="negotiate", rounds=3))
    assert both.key() == "view_radius=2;rounds=3"
    assert both.label() == "View radius 2; negotiate, 3 rounds"
    # Worlds with events: from the episodes' stats.
    assert setting_of(StrategySpec(policy="greedy"), [{"events": 0}, {"events": 2}]).key() == "events"
    assert setting_of(StrategySpec(policy="greedy"), [{"events": 0}]).paper
    assert setting_of(None) == Setting()
    assert Setting(navigation="llm").key() == "navigation=llm"
    assert Setting(stream_goals=20, stream_rate=0.5).key() == "stream_goals=20;stream_rate=0.5"
    assert Setting(stream_goals=20).dynamic and Setting(events=True).dynamic and not Setting().dynamic


def test_setting_column_and_paper_numbers(beyond: tuple[Path, dict[str, Any]]) -> None:
    out, paths = beyond
    table = {r["name"]: r for r in _table(paths["csv"])}
    assert set(table) == set(ROWS)
    for name, (_, key) in ROWS.items():
        assert table[name]["setting"] == key, name
        # Paper numbers stand beside the paper's rows only.
        assert bool(table[name]["paper"]) == (key == "paper"), name
    assert table["Greedy"]["paper"] == "17.93" and table["Optimal"]["paper"] == "13.93"
    # The message columns come from the episodes' stats: means per episode.
    with Store(out, create=False) as store:
        for name in ("Greedy, negotiate 1 round", "Greedy, negotiate 2 rounds"):
            eps = store.episodes(strategy=name)
            assert float(table[name]["messages"]) == pytest.approx(
                np.mean([e.stats["messages"] for e in eps]), abs=1e-4)
            assert float(table[name]["message_tokens"]) == pytest.approx(
                np.mean([e.stats["message_tokens"] for e in eps]), abs=1e-4)
    # Declare-then-rank keeps the assignment: same makespans, and two rounds say twice as much.
    one, two = table["Greedy, negotiate 1 round"], table["Greedy, negotiate 2 rounds"]
    assert one["mean"] == two["mean"] == table["Greedy"]["mean"]
    assert float(two["messages"]) == pytest.approx(2 * float(one["messages"]))
    assert table["Greedy"]["messages"] == "" and table["Greedy, view radius 5"]["service_mean"] == ""


def test_sections_never_mix_settings(beyond: tuple[Path, dict[str, Any]]) -> None:
    _, paths = beyond
    setting = {r["strategy"]: r["setting"] for r in _table(paths["csv"])}
    md = paths["md"].read_text()
    sections = {t: rows for t, rows in _md_sections(md).items() if t.startswith("Setting: ")}
    labels = {
        "paper": "The paper's setting: full information, one round, static world, BFS moves",
        "view_radius=5": "View radius 5", "view_radius=3": "View radius 3",
        "view_radius=3;goals_known": "View radius 3, goals known",
        "rounds=1": "Full information; negotiate, 1 round", "rounds=2": "Full information; negotiate, 2 rounds",
    }
    assert sorted(sections) == sorted(f"Setting: {v}" for v in labels.values())
    assert list(sections)[0] == f"Setting: {labels['paper']}"  # the paper's setting first
    seen = []
    for title, rows in sections.items():
        keys = {setting[r[0]] for r in rows}
        assert len(keys) == 1, (title, keys)  # one setting per section
        assert title == f"Setting: {labels[keys.pop()]}"
        seen += [r[0] for r in rows]
    assert sorted(seen) == sorted(ROWS)  # every row exactly once
    # Setting-specific columns: messages only in the negotiate sections.
    head = {t: next(line for line in md.split(f"## {t}\n", 1)[1].splitlines() if line.startswith("| Strategy"))
            for t in sections}
    for title, header in head.items():
        assert ("Messages / episode" in header) == ("negotiate" in title), title
        assert "Service time" not in header and "Invalid moves" not in header
    assert "Compare these rows only with each other." in md
    # The HTML page: one table per setting, rows checked by their data attributes.
    page = paths["html"].read_text()
    tables = re.findall(r'<table[^>]*data-setting="([^"]+)"[^>]*>(.*?)</table>', page, flags=re.S)
    assert sorted(htmllib.unescape(k) for k, _ in tables) == sorted(labels)
    for key, body in tables:
        names = [htmllib.unescape(n) for n in re.findall(r'<tr data-strategy="([^"]+)">', body)]
        assert names and {setting[n] for n in names} == {htmllib.unescape(key)}
    assert page.count('id="table1"') == 1
    # The text table printed at the end of a run: one block per setting.
    assert "== View radius 5 ==" in paths["text"] and "== Full information; negotiate, 2 rounds ==" in paths["text"]


def test_figures_when_the_rows_exist(beyond: tuple[Path, dict[str, Any]]) -> None:
    out, paths = beyond
    names = [p.name for p in paths["figures"]]
    assert names == [FIG_BY_AGENTS, FIG_DISTRIBUTION, FIG_VIEW_RADIUS, FIG_ROUNDS]
    for p in paths["figures"]:
        assert p.read_bytes()[:8] == PNG and p.stat().st_size > 10_000
    assert not (out / FIG_SERVICE).exists()  # no dynamic rows
    page = paths["html"].read_text()
    assert page.count('src="data:image/png;base64,') == 4
    for fig in (FIG_VIEW_RADIUS, FIG_ROUNDS):
        stem = fig[:-4]
        assert f'<figure id="{stem}">' in page and f'href="#{stem}"' in page
    md = paths["md"].read_text()
    assert f"]({FIG_VIEW_RADIUS})" in md and f"]({FIG_ROUNDS})" in md
    # The gap figures compare rows side by side: only the paper's setting.
    assert "Mean steps above Optimal by number of agents (the paper's setting only)" in md


def test_paper_setting_report_is_one_table(tmp_path: Path) -> None:
    rows = {k: v for k, v in ROWS.items() if v[1] == "paper"}
    out = _run(tmp_path, rows, worlds=6)
    paths = write_report(out, n_boot=200)
    md = paths["md"].read_text()
    assert "## Setting" not in md and "Compare these rows" not in md
    assert [p.name for p in paths["figures"]] == [FIG_BY_AGENTS, FIG_DISTRIBUTION]
    assert {r["setting"] for r in _table(paths["csv"])} == {"paper"}
    page = paths["html"].read_text()
    assert page.count("<table") == 1 and "data-setting" not in page
    assert "==" not in paths["text"]


# --------------------------------------------------------------------- dynamic worlds (stats)

WORLDS = {"w1": 2, "w2": 3, "w3": 2}


def _scenario(k: int) -> dict[str, Any]:
    return {"size": 5, "agents": [[0, i] for i in range(k)], "goals": [[4, i] for i in range(k)], "obstacles": []}


def _episode(world: str, strategy: str, makespan: int, optimal: int, stats: dict[str, Any]) -> EpisodeRecord:
    return episode_record(world, strategy, k=WORLDS[world], makespan=makespan, optimal=optimal, stats=stats)


# world -> (makespan, events, goals_served, goals_total, service_mean, service_max, throughput_100)
DYNAMIC = {
    "Greedy": {"w1": (12, 3, 5, 5, 4.0, 9, 41.7), "w2": (14, 2, 4, 5, 6.0, 8, 28.6),
               "w3": (11, 1, 3, 3, 5.0, 7, 27.3)},
    "Random": {"w1": (15, 3, 5, 5, 7.0, 12, 33.3), "w2": (18, 2, 3, 5, 9.5, 15, 16.7),
               "w3": (13, 1, 3, 3, 6.0, 9, 23.1)},
}


@pytest.fixture()
def dynamic_store(tmp_path: Path) -> Path:
    out = tmp_path / "dyn"
    with Store(out) as store:
        store.register_worlds((w, _scenario(k)) for w, k in WORLDS.items())
        specs = [StrategySpec(name="Greedy static", policy="greedy"),
                 StrategySpec(name="Greedy", policy="greedy"), StrategySpec(name="Random", policy="random")]
        run = open_run(store, specs)
        for w in WORLDS:  # the same policy on static copies of the worlds: its own (paper) setting
            store.add_episode(_episode(w, "Greedy static", 10, 9, {}), run_id=run)
        for name, per_world in DYNAMIC.items():
            for w, (mk, ev, served, total, smean, smax, thr) in per_world.items():
                stats = {"events": ev, "goals_served": served, "goals_total": total, "service_mean": smean,
                         "service_max": smax, "throughput_100": thr}
                store.add_episode(_episode(w, name, mk, 9, stats), run_id=run)
        store.end_run(run, "finished")
    return out


def test_dynamic_stats_by_hand(dynamic_store: Path) -> None:
    paths = write_report(dynamic_store, n_boot=2000)
    table = {r["name"]: r for r in _table(paths["csv"])}
    assert table["Greedy static"]["setting"] == "paper"
    gr, rnd = table["Greedy"], table["Random"]
    assert gr["setting"] == rnd["setting"] == "events"
    assert gr["paper"] == "" and table["Greedy static"]["paper"] == "17.93"
    assert float(gr["service_mean"]) == pytest.approx(5.0)
    ci = bootstrap_ci(np.array([4.0, 6.0, 5.0]), n_boot=2000)
    assert (float(gr["service_mean_low"]), float(gr["service_mean_high"])) == (
        pytest.approx(ci.low, abs=1e-4), pytest.approx(ci.high, abs=1e-4))
    assert gr["service_max"] == "9" and rnd["service_max"] == "15"
    assert float(gr["goals_served"]) == pytest.approx(4.0) and float(gr["goals_total"]) == pytest.approx(13 / 3,
                                                                                                        abs=1e-4)
    assert float(gr["throughput_100"]) == pytest.approx((41.7 + 28.6 + 27.3) / 3, abs=1e-4)
    assert float(rnd["service_mean"]) == pytest.approx((7.0 + 9.5 + 6.0) / 3, abs=1e-4)
    md = paths["md"].read_text()
    sections = _md_sections(md)
    dyn = sections["Setting: Full information; dynamic world (events)"]
    assert [r[0] for r in dyn] == ["Greedy", "Random"]
    assert [r[0] for r in sections["Setting: The paper's setting: full information, one round, static world, "
                                   "BFS moves"]] == ["Greedy static"]
    header = next(line for line in md.split("dynamic world (events)\n", 1)[1].splitlines()
                  if line.startswith("| Strategy"))
    cols = [c.strip() for c in header.strip("|").split(" | ")]
    greedy = dict(zip(cols, dyn[0], strict=True))
    assert greedy["Goals served / episode"] == "4.0 of 4.3"
    assert greedy["Service time mean [95% CI]"].startswith("5.00 [")
    assert greedy["Service time max"] == "9" and greedy["Throughput / 100 steps"] == "32.53"
    assert "References in this setting: Greedy." in md  # Random is compared with the setting's own Greedy
    assert (dynamic_store / FIG_SERVICE).read_bytes()[:8] == PNG
    assert FIG_SERVICE in [p.name for p in paths["figures"]]
    assert not (dynamic_store / FIG_VIEW_RADIUS).exists() and not (dynamic_store / FIG_ROUNDS).exists()
    assert 'href="#fig-service-time"' in paths["html"].read_text()


STREAM = {
    "Greedy": ("{policy: greedy}", "paper"),
    "Greedy, stream": ("{policy: greedy, stream_goals: 20, stream_rate: 0.5}", "stream_goals=20;stream_rate=0.5"),
    "Optimal every step, stream": ("{policy: optimal, ranking: every-step, stream_goals: 20, stream_rate: 0.5}",
                                   "stream_goals=20;stream_rate=0.5"),
    "Random, stream": ("{policy: random, stream_goals: 20, stream_rate: 0.5}", "stream_goals=20;stream_rate=0.5"),
    "Greedy, faster stream": ("{policy: greedy, stream_goals: 20, stream_rate: 2.0}", "stream_goals=20;stream_rate=2"),
}


def test_task_stream_rows(tmp_path: Path) -> None:
    out = _run(tmp_path, STREAM, worlds=6)
    paths = write_report(out, n_boot=1000)
    table = {r["name"]: r for r in _table(paths["csv"])}
    for name, (_, key) in STREAM.items():
        assert table[name]["setting"] == key, name
    md = paths["md"].read_text()
    sections = _md_sections(md)
    assert [r[0] for r in sections["Setting: Full information; task stream (20 goals, rate 0.5 per step)"]] == [
        "Greedy, stream", "Optimal every step, stream", "Random, stream"]
    assert [r[0] for r in sections["Setting: Full information; task stream (20 goals, rate 2 per step)"]] == [
        "Greedy, faster stream"]
    with Store(out, create=False) as store:
        for name in ("Greedy, stream", "Random, stream"):
            eps = store.episodes(strategy=name)
            assert all(e.stats["events"] == 20 for e in eps)
            per_world = np.array([e.stats["service_mean"] for e in sorted(eps, key=lambda e: e.world)])
            ci = bootstrap_ci(per_world, n_boot=1000)
            row = table[name]
            assert float(row["service_mean"]) == pytest.approx(ci.mean, abs=1e-4)
            assert float(row["service_mean_low"]) == pytest.approx(ci.low, abs=1e-4)
            assert int(row["service_max"]) == max(e.stats["service_max"] for e in eps)
            assert float(row["goals_served"]) == pytest.approx(np.mean([e.stats["goals_served"] for e in eps]),
                                                               abs=1e-4)
            assert row["paper"] == ""
    assert (out / FIG_SERVICE).read_bytes()[:8] == PNG
    assert "Mean service time per goal in the dynamic settings" in md
    assert "Service time mean [95% CI]" not in md.split("## Setting: Full information; task stream", 1)[0]


def test_lifelong_preset_worlds_are_their_own_setting(tmp_path: Path) -> None:
    exp = tmp_path / "e.yaml"
    exp.write_text(f"""
worlds: {{preset: lifelong, count: 4, seed: 0}}
strategies:
  - {{name: Greedy, policy: greedy}}
  - {{name: Optimal every step, policy: optimal, ranking: every-step, execution: reference}}
out: {tmp_path / "out"}
""")
    run_experiment(exp, workers=1, progress=False, report=False, log=lambda _m: None)
    paths = write_report(tmp_path / "out", n_boot=200)
    assert {r["setting"] for r in _table(paths["csv"])} == {"events"}
    md = paths["md"].read_text()
    assert "## Setting: Full information; dynamic world (events)" in md and "(the paper's setting" not in md
    assert (tmp_path / "out" / FIG_SERVICE).exists()


# --------------------------------------------------------------------- replays


def test_replay_shows_messages_at_their_step(beyond: tuple[Path, dict[str, Any]], tmp_path: Path) -> None:
    from goalassign.replay import frames, load_episode, write_replay

    out, _ = beyond
    name = "Greedy, negotiate 2 rounds"
    with Store(out, create=False) as store:
        ep = min(store.episodes(strategy=name, heavy=True), key=lambda e: (e.makespan, e.world))
    steps = ep.steps
    assert steps and all(len(s.messages) == 2 * len(s.agents) for s in steps)  # every agent, both rounds
    # A declaration is the agent's first choice at that step (greedy ranks the same in every round).
    for s in steps:
        first = {a: f"goal {goal_label(r[0])}" for a, r in zip(s.agents, s.rankings, strict=True) if r}
        for (_, a, text), agent in zip(s.messages, [*s.agents, *s.agents], strict=True):
            assert a == agent and text == first.get(a, "no goal")
        assert [r for r, _, _ in s.messages] == [1] * len(s.agents) + [2] * len(s.agents)
    sc, loaded = load_episode(out, world=ep.world, strategy=name)
    frs = frames(sc, loaded)
    by_t = {s.t: s for s in steps}
    for fr in frs:
        if fr["t"] in by_t:
            assert fr["messages"] == list(by_t[fr["t"]].messages)
    page = write_replay(out, world=ep.world, strategy=name, out=tmp_path / "r.html").read_text()
    step0 = steps[0]
    r, a, text = step0.messages[-1]
    assert f"messages before the ranking at t={step0.t}:" in page
    assert f"round {r}, agent {a + 1}: {text}" in page
    gif = write_replay(out, world=ep.world, strategy=name, out=tmp_path / "r.gif")
    assert gif.read_bytes()[:6] in (b"GIF89a", b"GIF87a")
    # A row without negotiation shows no messages.
    plain = write_replay(out, world=ep.world, strategy="Greedy", out=tmp_path / "g.html").read_text()
    assert "messages before the ranking" not in plain


def test_step_record_messages_round_trip() -> None:
    rec = StepRecord(t=3, agents=(0, 1), positions=((0, 0), (1, 1)), rankings=((1, 0), (0,)), targets=(1, 0),
                     status=("ok", "ok"), reasoning=(None, None), messages=((1, 0, "goal B"), (1, 1, "goal A")))
    row = rec.to_row()
    assert row["messages"] == [{"round": 1, "agent": "1", "text": "goal B"},
                               {"round": 1, "agent": "2", "text": "goal A"}]
    assert StepRecord.from_row(row) == rec
    old = {k: v for k, v in row.items() if k != "messages"}  # a step row of an earlier store
    assert "messages" not in StepRecord.from_row(old).to_row()
    assert StepRecord.from_row(old).to_row() == old


# --------------------------------------------------------------------- navigation llm

# A hand-worked 3x3 world: agent 1 at (0, 0) for goal A at (0, 2), agent 2 at (2, 0) for goal B at (2, 2),
# an obstacle in the middle; rank once gives A to 1 and B to 2.
HAND = "size: 3\nagents: [[0, 0], [2, 0]]\ngoals: [[0, 2], [2, 2]]\nobstacles: [[1, 1]]\n"
#: (agent, t) -> the scripted move answer.
MOVES = {
    (1, 0): "down",              # off the grid: invalid, a stay
    (2, 0): '{"move": "right"}',  # to (2, 1)
    (1, 1): '{"move": "right"}',  # to (0, 1)
    (2, 1): "right",             # to (2, 2) = B: agent 2 arrives at t=2
    (1, 2): "right",             # to (0, 2) = A: agent 1 arrives at t=3
}
_WHO = re.compile(r"You are agent (\d+), at \((\d+), (\d+)\), at t=(\d+) on")


@pytest.fixture()
def navigator() -> Iterator[tuple[str, list[tuple[int, int]]]]:
    from fakeopenai import Loopback, QuietHandler, completion, read_request, send
    from oracles import greedy_order, read_table

    asked: list[tuple[int, int]] = []

    class Handler(QuietHandler):
        def do_POST(self) -> None:
            body, text = read_request(self)
            who = _WHO.search(text)
            if who is None:  # a ranking request: Greedy's order
                _, letters, mine, _ = read_table(text)
                answer = json.dumps({"reasoning": "r", "explanation": "e", "ranking": greedy_order(letters, mine)})
            else:
                key = (int(who.group(1)), int(who.group(4)))
                asked.append(key)
                answer = MOVES.get(key, "stay")
            send(self, 200, completion(answer, body.get("model"), 30, 5))

    server = Loopback(Handler)
    try:
        yield server.url, asked
    finally:
        server.close()


def test_navigation_section_and_replay_moves(tmp_path: Path, navigator: tuple[str, list[tuple[int, int]]],
                                             monkeypatch: pytest.MonkeyPatch) -> None:
    from goalassign.replay import write_replay

    monkeypatch.setenv("NO_PROXY", "127.0.0.1,localhost")
    url, asked = navigator
    (tmp_path / "worlds").mkdir()
    (tmp_path / "worlds" / "hand.yaml").write_text(HAND)
    exp = tmp_path / "e.yaml"
    exp.write_text(f"""
worlds: {{dir: worlds}}
record_steps: all
llm_cache: {tmp_path / "cache.sqlite"}
strategies:
  - {{name: Greedy, policy: greedy, ranking: once}}
  - {{name: Navigator, policy: llm, base_url: "{url}", model: navigator, template: compact, ranking: once,
      navigation: llm, max_retries: 0}}
out: {tmp_path / "out"}
""")
    run_experiment(exp, workers=1, progress=False, report=False, log=lambda _m: None)
    assert sorted(asked) == sorted(MOVES)
    paths = write_report(tmp_path / "out", n_boot=200)
    table = {r["name"]: r for r in _table(paths["csv"])}
    assert table["Greedy"]["setting"] == "paper" and table["Navigator"]["setting"] == "navigation=llm"
    nav = table["Navigator"]
    assert (nav["mean"], nav["invalid_moves"], nav["nav_calls"], nav["paper"]) == ("3.0", "1.0", "5.0", "")
    md = paths["md"].read_text()
    sec = md.split("## Setting: Full information; LLM navigation\n", 1)[1].split("\n## ", 1)[0]
    header = next(line for line in sec.splitlines() if line.startswith("| Strategy"))
    row = next(line for line in sec.splitlines() if line.startswith("| Navigator"))
    cells = dict(zip([c.strip() for c in header.strip("|").split(" | ")],
                     [c.strip() for c in row.strip("|").split(" | ")], strict=True))
    assert (cells["Invalid moves / episode"], cells["Navigation calls / episode"]) == ("1.0", "5.0")
    assert "Invalid moves" not in md.split("## Setting: Full information; LLM navigation", 1)[0]
    page = write_replay(tmp_path / "out", world="hand", strategy="Navigator", out=tmp_path / "n.html").read_text()
    assert "agent 1: -> A  ranking A > B  move down: illegal, stays" in page
    assert "agent 2: -> B  ranking B > A  move right" in page


# --------------------------------------------------------------------- the page in a real browser


@pytest.fixture(scope="module")
def driver(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Any]:
    browser = shutil.which("chromium") or shutil.which("chromium-browser")
    chromedriver = shutil.which("chromedriver")
    if not browser or not chromedriver:
        pytest.skip("chromium and chromedriver are not installed (apt-get install chromium chromium-driver)")
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    opts.binary_location = browser
    for flag in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync",
                 "--no-first-run", "--window-size=1280,800", "--hide-scrollbars",
                 f"--user-data-dir={tmp_path_factory.mktemp('chrome-profile')}"):
        opts.add_argument(flag)
    drv = webdriver.Chrome(options=opts, service=Service(executable_path=chromedriver))
    drv.set_page_load_timeout(30)
    try:
        yield drv
    finally:
        drv.quit()


def test_sections_and_figures_in_chromium(beyond: tuple[Path, dict[str, Any]], driver: Any) -> None:
    from selenium.webdriver.common.by import By

    _, paths = beyond
    setting = {r["name"]: r["setting"] for r in _table(paths["csv"])}
    driver.get(paths["html"].resolve().as_uri())
    tables = driver.find_elements(By.CSS_SELECTOR, "table.setting")
    assert len(tables) == 6
    for t in tables:
        rows = t.find_elements(By.CSS_SELECTOR, "tbody tr")
        assert rows and {setting[r.get_attribute("data-strategy")] for r in rows} == {t.get_attribute("data-setting")}
        # Each table sits in its setting's section, under the section's heading.
        section = t.find_element(By.XPATH, "ancestor::section[1]")
        assert section.find_element(By.TAG_NAME, "h2").text.startswith("Setting: ")
    negotiate = driver.find_element(By.CSS_SELECTOR, 'table[data-setting="rounds=2"]')
    headers = [th.text for th in negotiate.find_elements(By.TAG_NAME, "th")]
    assert headers[-2:] == ["Messages / episode", "Message tokens / episode"]
    # Every figure decodes, and the links of the contents list lead to the new ones.
    for img in driver.find_elements(By.TAG_NAME, "img"):
        assert driver.execute_script("return arguments[0].complete && arguments[0].naturalWidth", img) > 300
    for stem in ("fig-view-radius", "fig-negotiation-rounds"):
        link = driver.find_element(By.CSS_SELECTOR, f'a[href="#{stem}"]')
        link.click()
        assert driver.execute_script("return location.hash") == f"#{stem}"
        top = driver.execute_script(f"return document.getElementById('{stem}').getBoundingClientRect().top")
        assert abs(top) < 5  # scrolled to the figure
