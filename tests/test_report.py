"""The report: numbers checked by hand on a small store, the bootstrap CI, the HTML page in Chromium,
exports and replays."""

from __future__ import annotations

import csv
import math
import re
import shutil
import subprocess
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from goalassign.experiment import Store, run_experiment
from goalassign.records import EpisodeRecord
from goalassign.report import compute_table, write_report
from goalassign.spec import StrategySpec
from goalassign.stats import bootstrap_ci
from storehelp import episode_record, open_run

WORLDS = {  # id -> agents
    "w1": 2, "w2": 3, "w3": 2,
}


def _scenario(k: int) -> dict[str, Any]:
    return {"size": 5, "agents": [[0, i] for i in range(k)], "goals": [[4, i] for i in range(k)], "obstacles": []}


def _episode(world: str, strategy: str, makespan: int, static: int, optimal: int, collisions: int = 0,
             failed: bool = False, stats: dict[str, Any] | None = None) -> EpisodeRecord:
    calls = [{"step": 0, "agent": 1, "model": "m", "prompt_tokens": 100, "completion_tokens": 10}] if stats else []
    return episode_record(world, strategy, k=WORLDS[world], makespan=makespan, static=static, optimal=optimal,
                          collisions=collisions, failed=failed, stats=stats, calls=calls)


@pytest.fixture()
def small_store(tmp_path: Path) -> Path:
    out = tmp_path / "store"
    with Store(out) as store:
        store.register_worlds((w, _scenario(k)) for w, k in WORLDS.items())
        run = open_run(store, [StrategySpec(name="Optimal", policy="optimal"),
                               StrategySpec(name="Greedy", policy="greedy")])
        for w, opt in zip(WORLDS, (10, 12, 8), strict=True):
            store.add_episode(_episode(w, "Optimal", opt, opt, opt), run_id=run)
        greedy = {"w1": (12, 11, 10, 1), "w2": (12, 12, 12, 0), "w3": (11, 9, 8, 2)}
        for i, (w, (mk, st, opt, col)) in enumerate(greedy.items()):
            stats = {"calls": 3 + i, "prompt_tokens": 100, "completion_tokens": 10, "cost_usd": 0.01}
            store.add_episode(_episode(w, "Greedy", mk, st, opt, col, stats=stats), run_id=run)
        store.end_run(run, "finished")
    return out


def test_table_numbers_by_hand(small_store: Path) -> None:
    with Store(small_store, create=False) as store:
        rows = {r.strategy: r for r in compute_table(store, n_boot=2000)}
    opt, gr = rows["Optimal"], rows["Greedy"]
    # Optimal is scored statically (the paper's column): 10, 12, 8.
    assert opt.column == "static" and opt.mean == pytest.approx(10.0)
    assert opt.gap == 0 and opt.optimal_pct == 100 and opt.paper == 13.93
    # Greedy on the simulated makespan: 12, 12, 11; gaps 2, 0, 3.
    assert gr.column == "reference"
    assert gr.mean == pytest.approx(35 / 3)
    assert gr.gap == pytest.approx(5 / 3)
    assert gr.optimal_pct == pytest.approx(100 / 3)
    assert gr.collisions == 3 and gr.failures == 0
    assert gr.calls == 12 and gr.tokens == 330 and gr.cost_usd == pytest.approx(0.03)
    assert gr.paper == 17.93 and gr.worlds == 3 and gr.episodes == 3
    assert gr.gap_by_agents == {2: pytest.approx(2.5), 3: pytest.approx(0.0)}
    ci = bootstrap_ci([12, 12, 11], n_boot=2000)
    assert (gr.ci_low, gr.ci_high) == (ci.low, ci.high)
    assert 11 <= gr.ci_low <= gr.mean <= gr.ci_high <= 12


def test_bootstrap_ci_known_sample() -> None:
    const = bootstrap_ci([7.0] * 20)
    assert (const.mean, const.low, const.high) == (7.0, 7.0, 7.0)
    # 50 zeros and 50 ones: mean 0.5, standard error 0.05, so the 95% CI is about 0.5 +- 0.098.
    ci = bootstrap_ci([0.0, 1.0] * 50, n_boot=20_000, seed=1)
    assert ci.mean == 0.5
    assert ci.low == pytest.approx(0.40, abs=0.015) and ci.high == pytest.approx(0.60, abs=0.015)
    # Seeded: the same numbers every time.
    assert bootstrap_ci([0.0, 1.0] * 50, n_boot=20_000, seed=1) == ci
    x = np.random.default_rng(0).normal(3.0, 2.0, 400)
    b = bootstrap_ci(x)
    half = 1.96 * x.std(ddof=1) / math.sqrt(len(x))
    assert b.low == pytest.approx(x.mean() - half, abs=0.03) and b.high == pytest.approx(x.mean() + half, abs=0.03)


def test_report_files(small_store: Path) -> None:
    paths = write_report(small_store, n_boot=500)
    md = paths["md"].read_text()
    assert "| Greedy | 11.67 [" in md and "17.93" in md and "13.93" in md
    with paths["csv"].open() as fh:
        table = list(csv.DictReader(fh))
    assert [r["strategy"] for r in table] == ["Optimal", "Greedy"]
    assert table[1]["gap"] == "1.6667"  # rounded to 4 decimals, not 1.6666666666666667
    for fig in paths["figures"]:
        assert fig.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    page = paths["html"].read_text()
    assert page.count('src="data:image/png;base64,') == 2
    assert "<link" not in page and "http://" not in page and "https://" not in page  # self-contained


def _chromium() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        path = shutil.which(name)
        if path:
            return path
    return None


CHROME_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--no-first-run", "--disable-background-networking",
                "--disable-component-update", "--disable-sync", "--disable-quic", "--hide-scrollbars"]


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    tmp = tmp_path_factory.mktemp("run")
    exp = tmp / "e.yaml"
    exp.write_text(f"""
title: Report test
worlds: {{preset: paper, count: 25, seed: 0}}
strategies:
  - {{name: Optimal, policy: optimal}}
  - {{name: Greedy, policy: greedy}}
  - {{name: Random, policy: random}}
  - {{name: Min-sum, policy: min-sum}}
out: {tmp / "out"}
record_steps: all
""")
    run_experiment(exp, workers=2, progress=False, report=True, log=lambda _m: None)
    return tmp / "out"


def test_html_report_in_chromium(run_dir: Path, tmp_path: Path) -> None:
    chromium = _chromium()
    if chromium is None:
        pytest.skip("chromium is not installed (apt-get install chromium)")
    page = (run_dir / "report.html").resolve()
    url = page.as_uri()
    profile = tmp_path / "profile"
    dom = subprocess.run([chromium, *CHROME_FLAGS, f"--user-data-dir={profile}", "--dump-dom", url],
                         capture_output=True, text=True, timeout=120)
    assert dom.returncode == 0, dom.stderr[-2000:]
    html = dom.stdout
    assert "<table" in html and "Report test" in html
    for name in ("Optimal", "Greedy", "Random", "Min-sum"):
        assert f'<tr data-strategy="{name}">' in html
    assert len(re.findall(r'<img[^>]+src="data:image/png;base64,[A-Za-z0-9+/=]{1000,}"', html)) == 2
    shot = tmp_path / "shot.png"
    res = subprocess.run([chromium, *CHROME_FLAGS, f"--user-data-dir={profile}", f"--screenshot={shot}",
                          "--window-size=1200,2000", url], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr[-2000:]
    data = shot.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000
    shutil.copy(shot, run_dir / "screenshot.png")  # kept for a look by hand


def test_export(run_dir: Path, tmp_path: Path) -> None:
    from goalassign.cli import main

    with pytest.raises(SystemExit) as ex:
        main(["export", str(run_dir), "--to", str(tmp_path)])
    assert ex.value.code == 0
    with (tmp_path / "episodes.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 100
    for col in ("world", "strategy", "trial", "agents", "makespan", "failed", "collisions", "model_used"):
        assert col in rows[0]
    assert (tmp_path / "calls.csv").read_text().startswith("world,strategy,trial,seq")
    pd = pytest.importorskip("pandas")
    df = pd.read_parquet(tmp_path / "episodes.parquet")
    assert len(df) == 100 and set(df["strategy"]) == {"Optimal", "Greedy", "Random", "Min-sum"}
    assert df.groupby("strategy")["makespan"].count().eq(25).all()
    assert len(pd.read_parquet(tmp_path / "calls.parquet")) == 0


@pytest.mark.parametrize("suffix", [".html", ".gif"])
def test_replay(run_dir: Path, tmp_path: Path, suffix: str) -> None:
    from goalassign.replay import write_replay

    with Store(run_dir, create=False) as store:
        ep = min((e for e in store.episodes(strategy="Greedy")), key=lambda e: e.makespan)
    out = write_replay(run_dir, world=ep.world, strategy="Greedy", out=tmp_path / f"r{suffix}")
    data = out.read_bytes()
    if suffix == ".gif":
        from PIL import Image

        assert data[:6] in (b"GIF89a", b"GIF87a")
        with Image.open(out) as im:
            assert im.n_frames == ep.makespan + 1
    else:
        text = data.decode()
        assert "<svg" in text and "ranking" in text and ep.world in text


def test_replay_errors(run_dir: Path, tmp_path: Path) -> None:
    from goalassign.cli import main

    for args in (["--world", "nope", "--strategy", "Greedy"], ["--world", "w00000", "--strategy", "nope"]):
        with pytest.raises(SystemExit) as ex:
            main(["replay", str(run_dir), *args, "--out", str(tmp_path / "x.gif")])
        assert ex.value.code == 2
