"""Scoring a study: each answer (or each team's rankings) walked like a strategy, and report rows.

* **planner** answers (and imported assignments) are scored statically, as the
  paper scored its human spreadsheets: the assignment's max BFS distance
  (:func:`goalassign.solvers.assignment_cost`). They are also walked by the
  reference simulation (each agent ranks its assigned goal first).
* **agent** answers: once every agent of a world is ranked within a team, the
  rankings are resolved by agent index and walked by the reference simulation,
  exactly as an LLM row that ranks once (:class:`HumanPolicy`).

:func:`study_rows` returns one dict per human row with the keys of
:func:`goalassign.report.compute_table` rows plus ``participants`` and
``decision_s`` (mean seconds per task); :func:`baseline_rows` scores Optimal,
Greedy and Random on the study's worlds for a report of a study on its own.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..distance import Distances
from ..policies.base import Policy
from ..state import AgentView, Ranking
from ..world import Scenario, goal_index
from .store import StudyStore, Task


class HumanPolicy(Policy):
    """Returns stored human rankings (0-based agent -> goal indices), to be run with ranking 'once'."""

    name = "human"

    def __init__(self, rankings: dict[int, list[int]]) -> None:
        super().__init__("full")
        self.rankings = rankings

    def rank(self, view: AgentView) -> Ranking:
        remaining = set(view.remaining)
        mine = [g for g in self.rankings.get(view.index, []) if g in remaining]
        rest = [g for g in view.by_distance() if g not in mine]
        return Ranking(mine + rest, "ok" if not rest else "repaired")


@dataclass
class Scored:
    """One scored episode: a planner answer, or a team's complete rankings of one world."""

    label: str
    condition: str
    world: str
    agents: int
    participants: list[str]
    assignment: dict[str, str]
    static_makespan: int | None
    makespan: int
    failed: bool
    optimal: int | None
    seconds: list[float] = field(default_factory=list)
    source: str = "link"


def walk(scenario: Scenario, distances: Distances, rankings: dict[int, list[int]],
         max_steps: int = 100) -> tuple[dict[str, str], int | None, int, bool]:
    """(resolved assignment, static makespan, simulated makespan, failed) of rankings walked by the reference simulation."""
    from ..execution import run_episode

    res = run_episode(scenario, HumanPolicy(rankings), execution="reference", ranking="once",
                      max_steps=max_steps, strategy="human", distances=distances)
    letters = scenario.goal_labels
    assignment = {str(i + 1): letters[g] for i, g in enumerate(res.initial_targets) if g >= 0}
    return assignment, res.static_makespan, int(res.makespan), bool(res.failed)


def score_assignment(scenario: Scenario, distances: Distances, assignment: dict[str, str],
                     max_steps: int = 100) -> tuple[int | None, int, bool]:
    """(static, simulated, failed) of a complete planner assignment ``{"1": "A", ...}``."""
    from ..solvers import assignment_cost

    goal_of = np.array([goal_index(assignment[str(i + 1)]) for i in range(scenario.k)], dtype=np.int64)
    static, _ = assignment_cost(distances.matrix, goal_of)
    rankings = {i: [int(g)] for i, g in enumerate(goal_of)}
    _, _, simulated, failed = walk(scenario, distances, rankings, max_steps)
    return static, simulated, failed


def row_label(mode: str, condition: str, n_conditions: int) -> str:
    if mode == "planner":
        return "Human (planner)" if n_conditions <= 1 else f"Human (planner, {condition})"
    return f"Human (agent, {condition})"


def scored_episodes(store: StudyStore) -> list[Scored]:
    """Every scored episode of the study (practice tasks excluded)."""
    cfg = store.config()
    worlds = store.worlds()
    dist = {w: Distances(sc) for w, sc in worlds.items()}
    people = {p["id"]: p for p in store.participants()}
    n_cond = len(cfg.conditions)
    out: list[Scored] = []
    tasks = [t for t in store.tasks(scored_only=True) if t.answer is not None]
    planner = [t for t in tasks if t.agent is None]
    for t in planner:
        sc, d = worlds[t.world], dist[t.world]
        cond = people[t.participant]["condition"]
        static, simulated, failed = score_assignment(sc, d, t.answer["assignment"], cfg.max_steps)
        out.append(Scored(row_label("planner", cond, n_cond), cond, t.world, sc.k, [t.participant],
                          dict(t.answer["assignment"]), static, simulated, failed, d.optimal_makespan,
                          [] if t.seconds is None else [float(t.seconds)], people[t.participant]["source"]))
    teams: dict[tuple[str, str], list[Task]] = {}
    for t in tasks:
        if t.agent is not None:
            teams.setdefault((t.team, t.world), []).append(t)
    for (_team, wid), ts in sorted(teams.items()):
        sc, d = worlds[wid], dist[wid]
        if {t.agent for t in ts} != set(range(1, sc.k + 1)):
            continue  # not every agent of this world has ranked yet
        cond = people[ts[0].participant]["condition"]
        rankings = {int(t.agent or 0) - 1: [goal_index(x) for x in t.answer["ranking"]] for t in ts}
        assignment, static, simulated, failed = walk(sc, d, rankings, cfg.max_steps)
        out.append(Scored(row_label("agent", cond, n_cond), cond, wid, sc.k,
                          sorted({t.participant for t in ts}), assignment, static, simulated, failed,
                          d.optimal_makespan, [float(t.seconds) for t in ts if t.seconds is not None]))
    return out


def _row(name: str, column: str, eps: list[dict[str, Any]], n_boot: int, *, policy: str,
         participants: int | None = None, decision_s: float | None = None, note: str = "") -> dict[str, Any]:
    """A report row (the keys of goalassign.report.compute_table) from per-episode values."""
    from ..report import paired_stats

    per_world: dict[str, list[tuple[float, float]]] = {}
    agents: dict[str, int] = {}
    for ep in eps:
        per_world.setdefault(ep["world"], []).append(
            (float(ep["value"]), math.nan if ep["optimal"] is None else float(ep["optimal"])))
        agents[ep["world"]] = int(ep["agents"])
    ps = paired_stats(per_world, agents, n_boot)
    mean_ci, gap_ci, gaps, ok, opts = ps.mean_ci, ps.gap_ci, ps.gaps, ps.ok, ps.opts
    n_opt = sum(1 for ep in eps if ep["optimal"] is not None and float(ep["value"]) == float(ep["optimal"]))
    return {
        "strategy": name, "column": column,
        "mean": mean_ci.mean, "ci_low": mean_ci.low, "ci_high": mean_ci.high,
        "gap": gap_ci.mean, "gap_low": gap_ci.low, "gap_high": gap_ci.high,
        "optimal_pct": 100.0 * n_opt / len(eps) if eps else math.nan,
        "optimal_same_worlds": float(np.nanmean(opts)) if ok.any() else math.nan,
        "failures": sum(1 for ep in eps if ep["failed"]), "collisions": 0,
        "calls": None, "tokens": None, "cost_usd": None, "paper": None, "paper_row": None,
        "model": "people" if participants is not None else "-", "worlds": len(ps.worlds), "episodes": len(eps),
        "note": note, "skipped": False, "fallback": False, "policy": policy,
        "gaps": [float(g) for g in gaps[ok]],
        "gap_by_agents": ps.gap_by_agents,
        "participants": participants, "decision_s": decision_s,
    }


def study_rows(store: StudyStore, *, n_boot: int = 10_000, worlds: set[str] | None = None,
               episodes: list[Scored] | None = None) -> list[dict[str, Any]]:
    """One report row per human row (planner: static column; agent: the simulated makespan)."""
    eps = scored_episodes(store) if episodes is None else episodes
    if worlds is not None:
        eps = [e for e in eps if e.world in worlds]
    rows = []
    for label in dict.fromkeys(e.label for e in eps):
        mine = [e for e in eps if e.label == label]
        planner = label.startswith("Human (planner")
        column = "static" if planner else "executed"
        vals = [{"world": e.world, "agents": e.agents, "optimal": e.optimal, "failed": e.failed,
                 "value": (e.static_makespan if e.static_makespan is not None else e.makespan)
                 if planner else e.makespan} for e in mine]
        seconds = [s for e in mine for s in e.seconds]
        people = {p for e in mine for p in e.participants}
        decision = float(np.mean(seconds)) if seconds else None
        note = (f"{len(people)} participant(s), mean decision time "
                f"{'-' if decision is None else f'{decision:.1f} s'} per task")
        if planner:
            sims = [e.makespan for e in mine]
            note += f"; walked by the reference simulation: mean {np.mean(sims):.2f}"
        rows.append(_row(label, column, vals, n_boot, policy="human", participants=len(people),
                         decision_s=decision, note=note))
    return rows


def baseline_rows(worlds: dict[str, Scenario], *, n_boot: int = 10_000, seed: int = 0,
                  paper: bool = False) -> list[dict[str, Any]]:
    """Optimal (static), Greedy (every step, reference simulation) and Random (static) on ``worlds``.

    ``paper``: the worlds are the paper's distribution, so the rows carry the paper's Table I values.
    """
    from ..execution import run_strategy
    from ..experiment.runner import episode_seed
    from ..scoring import PAPER, paper_key
    from ..spec import StrategySpec

    specs = [("Optimal", StrategySpec(policy="optimal", execution="static"), "static", "optimal"),
             ("Greedy", StrategySpec(policy="greedy", ranking="every-step"), "executed", "greedy"),
             ("Random", StrategySpec(policy="random", execution="static"), "static", "random")]
    rows = []
    dist = {w: Distances(sc) for w, sc in worlds.items()}
    for name, spec, column, policy in specs:
        eps = []
        for i, (w, sc) in enumerate(worlds.items()):
            res = run_strategy(sc, spec, seed=episode_seed(seed, i, 0), distances=dist[w])
            value = res.static_makespan if column == "static" and res.static_makespan is not None else res.makespan
            eps.append({"world": w, "agents": sc.k, "optimal": res.optimal_makespan, "failed": res.failed,
                        "value": value})
        row = _row(name, column, eps, n_boot, policy=policy)
        key = paper_key(spec)
        if paper and key:
            row["paper"], row["paper_row"] = PAPER[key][1], key
        rows.append(row)
    return rows
