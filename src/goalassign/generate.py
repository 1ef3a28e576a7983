"""Seeded scenario generator.

World ``i`` of seed ``s`` comes from ``numpy.random.Generator(PCG64(SeedSequence([s, i])))``,
a bit generator whose streams numpy keeps identical across platforms and
versions, so the same seed gives the same worlds everywhere and world ``i`` does
not depend on how many worlds are asked for.

The ``paper`` preset follows the paper: N=20, k uniform in 2..6, obstacle count
uniform in 15..30, cells drawn uniformly without overlap (agents, then goals,
then obstacles). By default a world in which some agent cannot reach some goal
is rejected and redrawn; :class:`GenerateReport` says how many were.

Placement ``component`` (``GeneratorSpec.placement``; the ``scale-256`` preset)
places agents and goals on the largest 4-connected component of free cells
instead of rejecting a draw: the world is drawn exactly as above, and when some
agent or goal lies outside the largest component (ties: the first in label
order, :func:`goalassign.layouts.largest_component`), those agents and goals,
in file order (agents, then goals), are redrawn uniformly from the component's
free cells that no agent or goal holds, with the world's own random stream. The
obstacles are kept, so the density is exact; the free cells outside the
component stay free and nobody is placed on them. A draw that was already
connected is returned unchanged, so a world that drew fine under ``reject`` is
byte-identical under ``component``; the others never need a redraw (``rejected``
is 0), which is what lets 2,000 agents on 256x256 at 20% obstacles draw at all
(under ``reject`` nearly every such draw has some cell walled in). The paper's
presets keep ``reject``, the paper's rule.

The ``lifelong`` preset is the ``paper`` distribution plus a task stream: world
``i`` of seed ``s`` is exactly the ``paper`` world ``i`` of seed ``s``, with
``stream_goals`` (20) ``add_goal`` events arriving as a Poisson process of
``stream_rate`` (0.5) goals per step (:func:`goalassign.events.poisson_stream`,
seeded by ``(s, i)`` apart from the world's own stream).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, StrictInt, model_validator

from .layouts import GenerationError, largest_component
from .vocab import DEFAULT_STREAM_RATE, MAX_STREAM_GOALS, MAX_STREAM_RATE
from .world import MAX_AGENTS, MAX_SIZE, Scenario

__all__ = ["PRESETS", "GenerateReport", "GenerationError", "GeneratorSpec", "Layout", "Placement", "all_connected",
           "draw", "generate", "generate_one", "get_preset", "iter_worlds", "on_largest_component", "world_rng"]

Layout = Literal["random", "maze", "rooms", "warehouse"]
#: What a random layout does with a draw in which some agent or goal is walled off from the others.
Placement = Literal["reject", "component"]


class GeneratorSpec(BaseModel):
    """Parameters of the random world distribution (a preset is a named spec)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    size: int = Field(20, ge=2, le=MAX_SIZE, strict=True, description="Grid side N.")
    agents: tuple[StrictInt, StrictInt] = Field(
        (2, 6), description="Number of agents k, drawn uniformly from this inclusive range."
    )
    obstacles: tuple[StrictInt, StrictInt] | None = Field(
        (15, 30), description="Obstacle count, drawn uniformly from this inclusive range."
    )
    density: float | None = Field(
        None, ge=0.0, lt=1.0, description="Obstacle fraction of the cells (instead of a count)."
    )
    layout: Layout = Field(
        "random",
        description="'random': independent obstacle cells (the paper); 'maze', 'rooms', "
        "'warehouse': structured maps with agents and goals on free cells.",
    )
    require_reachable: bool = Field(
        True, strict=True, description="Reject (and redraw) worlds in which some agent cannot reach some goal."
    )
    max_attempts: int = Field(1000, ge=1, strict=True, description="Redraws allowed per world before giving up.")
    placement: Placement = Field(
        "reject", description="Random layout, require_reachable: 'reject' redraws a world with an agent or goal "
        "outside the others' component (the paper); 'component' moves those agents and goals onto the largest "
        "connected component instead (a connected draw is unchanged).",
    )
    stream_goals: int | None = Field(
        None, ge=1, le=MAX_STREAM_GOALS, strict=True,
        description="Dynamic worlds: a Poisson task stream of this many add_goal events on each world "
        "(goalassign.events.poisson_stream); none by default.",
    )
    stream_rate: float | None = Field(
        None, gt=0, le=MAX_STREAM_RATE, strict=True,
        description=f"With stream_goals: goals arriving per step (default {DEFAULT_STREAM_RATE}).",
    )

    @model_validator(mode="after")
    def _check(self) -> GeneratorSpec:
        lo, hi = self.agents
        if self.stream_rate is not None and self.stream_goals is None:
            raise ValueError("stream_rate applies only with stream_goals")
        if not (1 <= lo <= hi <= MAX_AGENTS):
            raise ValueError(f"agents range must satisfy 1 <= lo <= hi <= {MAX_AGENTS}")
        if self.obstacles is not None:
            olo, ohi = self.obstacles
            if not (0 <= olo <= ohi):
                raise ValueError("obstacles range must satisfy 0 <= lo <= hi")
        if self.layout == "random":
            if self.density is not None:
                n_obs = int(round(self.density * self.size * self.size))
            elif self.obstacles is not None:
                n_obs = self.obstacles[1]
            else:
                raise ValueError("a random layout needs 'obstacles' (a count range) or 'density'")
            if 2 * hi + n_obs > self.size * self.size:
                raise ValueError(
                    f"{2 * hi} agents+goals and {n_obs} obstacles do not fit in {self.size}x{self.size}"
                )
            if self.stream_goals and 2 * hi + n_obs + self.stream_goals > self.size * self.size:
                raise ValueError(f"{2 * hi} agents+goals, {n_obs} obstacles and a stream of {self.stream_goals} goals "
                                 f"do not fit in {self.size}x{self.size}")
        return self


PRESETS: dict[str, GeneratorSpec] = {
    "paper": GeneratorSpec(),
    # The paper's worlds (the same world for the same seed and index) plus a task stream (dynamic worlds).
    "lifelong": GeneratorSpec(stream_goals=20, stream_rate=DEFAULT_STREAM_RATE),
    "paper-large": GeneratorSpec(size=20, agents=(8, 12), obstacles=(15, 30)),
    "dense": GeneratorSpec(size=20, agents=(2, 6), obstacles=None, density=0.3),
    "scale-256": GeneratorSpec(size=256, agents=(1000, 1000), obstacles=None, density=0.2, placement="component"),
    # Structured layouts (goalassign.layouts): obstacles come from the layout.
    "maze-32": GeneratorSpec(size=32, agents=(2, 8), obstacles=None, layout="maze"),
    "rooms-32": GeneratorSpec(size=32, agents=(4, 12), obstacles=None, layout="rooms"),
    "warehouse-64": GeneratorSpec(size=64, agents=(20, 50), obstacles=None, layout="warehouse"),
    "maze-256": GeneratorSpec(size=256, agents=(100, 100), obstacles=None, layout="maze"),
    "warehouse-256": GeneratorSpec(size=256, agents=(1000, 1000), obstacles=None, layout="warehouse"),
}


@dataclass
class GenerateReport:
    """What a generation run produced: the worlds and how many draws were rejected."""

    scenarios: list[Scenario]
    rejected: int


def get_preset(name: str) -> GeneratorSpec:
    try:
        return PRESETS[name]
    except KeyError:
        raise ValueError(f"unknown preset {name!r}; choose from {', '.join(PRESETS)}") from None


def world_rng(seed: int, index: int) -> np.random.Generator:
    """The generator of world ``index`` under ``seed`` (platform-independent stream)."""
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence([int(seed), int(index)])))


def _draw_random(spec: GeneratorSpec, rng: np.random.Generator, k: int) -> Scenario:
    n = spec.size
    if spec.density is not None:
        n_obs = int(round(spec.density * n * n))
    else:
        assert spec.obstacles is not None
        n_obs = int(rng.integers(spec.obstacles[0], spec.obstacles[1] + 1))
    cells = rng.choice(n * n, size=2 * k + n_obs, replace=False)
    rc = np.stack(np.divmod(cells, n), axis=1).astype(np.int64)
    # Distinct in-grid cells by construction, so no from_cells validation: its per-cell Python loop
    # dominated generation at k=1000 on 256x256, where most draws are rejected as unreachable.
    obstacles = np.zeros((n, n), dtype=bool)
    obstacles[rc[2 * k :, 0], rc[2 * k :, 1]] = True
    return Scenario(n, rc[:k], rc[k : 2 * k], obstacles)


def draw(spec: GeneratorSpec, rng: np.random.Generator) -> Scenario:
    """One world from ``spec`` with no reachability check."""
    k = int(rng.integers(spec.agents[0], spec.agents[1] + 1))
    if spec.layout == "random":
        return _draw_random(spec, rng, k)
    from .layouts import draw_layout

    return draw_layout(spec, rng, k)


def on_largest_component(sc: Scenario, rng: np.random.Generator) -> Scenario:
    """``sc`` with its agents and goals outside the largest component redrawn onto it (module docstring).

    Raises :class:`GenerationError` when the component's free cells cannot hold them all.
    """
    comp = largest_component(sc.obstacles)
    cells = np.concatenate([sc.agents, sc.goals])
    outside = np.flatnonzero(~comp[cells[:, 0], cells[:, 1]])
    if outside.size == 0:
        return sc
    n = sc.size
    room = comp.copy()
    room[cells[:, 0], cells[:, 1]] = False
    free = np.flatnonzero(room.ravel())
    if free.size < outside.size:
        raise GenerationError(f"{sc.k} agents and {sc.k} goals do not fit in the {int(comp.sum())} cells of the "
                              f"largest connected component of a {n}x{n} grid")
    picked = free[rng.choice(free.size, size=outside.size, replace=False)]
    cells = cells.copy()
    cells[outside] = np.stack(np.divmod(picked, n), axis=1)
    return Scenario(n, cells[: sc.k], cells[sc.k :], sc.obstacles, sc.name, sc.meta)


def all_connected(sc: Scenario) -> bool:
    """Whether every agent can reach every goal (same answer as ``Distances(sc).feasible``).

    On a 4-connected grid reachability is symmetric and transitive, so this
    holds iff all agent and goal cells lie in one connected component of the
    free cells: one O(N^2) labelling instead of k BFS fields (which matters at
    k=1000 on 256x256, where most random draws are rejected).
    """
    from scipy import ndimage

    labels, _ = ndimage.label(~sc.obstacles, structure=[[0, 1, 0], [1, 1, 1], [0, 1, 0]])
    cells = np.concatenate([sc.agents, sc.goals])
    found = labels[cells[:, 0], cells[:, 1]]
    return bool((found > 0).all() and (found == found[0]).all())


def generate_one(spec: GeneratorSpec, seed: int, index: int) -> tuple[Scenario, int]:
    """World ``index`` of ``seed`` and the number of rejected draws before it."""
    rng = world_rng(seed, index)
    for attempt in range(spec.max_attempts):
        sc = draw(spec, rng)
        if spec.placement == "component" and spec.require_reachable and spec.layout == "random":
            sc = on_largest_component(sc, rng)
        if not spec.require_reachable or all_connected(sc):
            meta = {**sc.meta, "seed": int(seed), "index": int(index), "rejected": attempt}  # layouts keep "layout"
            out = Scenario(sc.size, sc.agents, sc.goals, sc.obstacles, f"w{index:05d}", meta)
            if spec.stream_goals is not None:  # a task stream, from its own random stream: the world is unchanged
                from dataclasses import replace

                from .events import poisson_stream

                rate = DEFAULT_STREAM_RATE if spec.stream_rate is None else spec.stream_rate
                out = replace(out, events=poisson_stream(out, spec.stream_goals, rate, (seed, index)))
            return out, attempt
    raise GenerationError(
        f"no world with every goal reachable after {spec.max_attempts} draws (seed {seed}, world {index})"
    )


def iter_worlds(spec: GeneratorSpec, count: int, seed: int = 0, start: int = 0) -> Iterator[tuple[Scenario, int]]:
    """Yield ``(scenario, rejected_draws)`` for worlds ``start .. start+count-1``."""
    for i in range(start, start + count):
        yield generate_one(spec, seed, i)


def generate(spec: GeneratorSpec | str = "paper", count: int = 100, seed: int = 0) -> GenerateReport:
    """Generate ``count`` worlds; ``spec`` is a :class:`GeneratorSpec` or a preset name."""
    if isinstance(spec, str):
        spec = get_preset(spec)
    worlds, rejected = [], 0
    for sc, rej in iter_worlds(spec, count, seed):
        worlds.append(sc)
        rejected += rej
    return GenerateReport(worlds, rejected)
