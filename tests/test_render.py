"""The labeled grid image: deterministic bytes, a golden image, and what it shows.

Regenerate the golden image after an intended change with
``GOALASSIGN_UPDATE_GOLDEN=1 pytest tests/test_render.py`` and look at it.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
from pathlib import Path

import matplotlib
import numpy as np
import pytest
from click.testing import CliRunner

from goalassign.cli import cli
from goalassign.render import corner_touches, draw_state, render_state
from goalassign.world import Scenario, save_scenario

GOLDEN = Path(__file__).parent / "golden"
UPDATE = os.environ.get("GOALASSIGN_UPDATE_GOLDEN") == "1"


def world() -> Scenario:
    return Scenario.from_cells(
        8,
        agents=[[0, 0], [3, 5], [7, 7]],
        goals=[[1, 4], [0, 6], [6, 2]],
        # (3,3)-(4,4) and (5,1)-(6,0) touch only at a corner; (2,6)-(2,7) share a side.
        obstacles=[[3, 3], [4, 4], [5, 1], [6, 0], [2, 6], [2, 7]],
        name="render",
    )


def pixels(png: bytes) -> np.ndarray:
    import matplotlib.image as mpimg

    return np.asarray(mpimg.imread(io.BytesIO(png), format="png"))


def test_same_state_same_bytes() -> None:
    sc = world()
    a = render_state(sc)
    b = render_state(sc, sc.agents.copy(), np.ones(3, bool), [0, 1, 2])
    assert a == b
    assert a[:8] == b"\x89PNG\r\n\x1a\n"
    assert b"Software" not in a and b"matplotlib" not in a.lower()  # no tool/version/time metadata


def test_size_and_colours() -> None:
    img = pixels(render_state(world()))
    assert img.shape[:2] == (480, 480)
    rgb = img[..., :3]
    def near(px: np.ndarray, colour: str) -> bool:
        return bool(np.abs(px - np.asarray(matplotlib.colors.to_rgb(colour))).max() < 0.1)
    assert near(rgb[2, 240], "#2e9d3a")  # top border green
    assert near(rgb[477, 240], "#f08c00")  # bottom border orange
    assert near(rgb[240, 2], "#f2d600")  # left border yellow
    assert near(rgb[240, 477], "#1f5fd6")  # right border blue
    # Cell (r, c) of an 8x8 grid: row 0 at the bottom.
    cell = (480 - 2 * 8.64) / 8
    def centre(r: int, c: int) -> np.ndarray:
        x = 8.64 + (c + 0.15) * cell
        y = 480 - 8.64 - (r + 0.15) * cell
        return rgb[int(y), int(x)]
    assert near(centre(3, 3), "black")  # obstacle
    assert near(centre(1, 4), "#d62728")  # goal A (red)
    assert near(centre(5, 5), "white")  # empty cell


def test_claimed_goals_and_finished_agents_disappear() -> None:
    sc = world()
    full = pixels(render_state(sc))
    later = pixels(render_state(sc, sc.agents, [True, True, False], [0, 1]))
    assert not np.array_equal(full, later)
    # Same as a world without agent 3 and goal C drawn at all? Compare a region far from them.
    assert np.array_equal(full[300:, :200], later[300:, :200])


def test_corner_touches() -> None:
    pairs = corner_touches(world().obstacles)
    assert sorted(pairs) == [((3, 3), (4, 4)), ((5, 1), (6, 0))]


def test_golden_image() -> None:
    png = render_state(world())
    path = GOLDEN / "render.png"
    meta_path = GOLDEN / "render.json"
    meta = {"sha256": hashlib.sha256(png).hexdigest(), "matplotlib": matplotlib.__version__}
    if UPDATE:
        GOLDEN.mkdir(exist_ok=True)
        path.write_bytes(png)
        meta_path.write_text(json.dumps(meta, indent=1) + "\n")
        return
    want = json.loads(meta_path.read_text())
    if want["matplotlib"] == matplotlib.__version__:
        assert meta["sha256"] == want["sha256"], "image bytes changed; see tests/golden/render.png"
    # Another matplotlib may encode or anti-alias a little differently: compare pixels loosely.
    diff = np.abs(pixels(png)[..., :3] - pixels(path.read_bytes())[..., :3])
    assert diff.mean() < 0.01


def test_draw_state_on_given_axes() -> None:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(3, 3), dpi=50)
    ax = fig.add_subplot()
    draw_state(ax, world(), remaining=[1])
    assert ax.get_xlim()[1] > 8 and len(ax.patches) > 5


def test_render_command(tmp_path: Path) -> None:
    f = save_scenario(world(), tmp_path / "w.yaml")
    out = tmp_path / "grid.png"
    res = CliRunner().invoke(cli, ["render", str(f), "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert out.read_bytes() == render_state(world().with_agents(world().agents))
    res = CliRunner().invoke(cli, ["render", str(tmp_path / "missing.yaml"), "--out", str(out)])
    assert res.exit_code != 0


@pytest.mark.parametrize("n", [2, 3, 40])
def test_other_sizes(n: int) -> None:
    sc = Scenario.from_cells(n, agents=[[0, 0]], goals=[[n - 1, n - 1]], obstacles=[[0, 1]])
    png = render_state(sc)
    assert png == render_state(sc) and pixels(png).shape[:2] == (480, 480)
