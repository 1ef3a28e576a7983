"""Benchmark: every strategy on the same worlds, summarised beside the paper.

Each strategy is run with the ``reference`` step simulation (unless it names
another execution), and every episode also records the *static* makespan of
the assignment resolved at t=0. The paper scored Optimal and Random statically
and Greedy / LLM agents by simulation; :mod:`goalassign.scoring` decides which
column each strategy is scored on (the same rule as the experiment report).
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from .errors import InputError
from .experiment.executors import Done, Executor, InlineExecutor, Lost, ProcessExecutor, drive
from .fileio import atomic_path, write_atomic
from .generate import GeneratorSpec, generate_one
from .runtime import Runtime
from .scoring import PAPER, paper_column, paper_key, scored_value, scoring
from .spec import StrategySpec
from .stats import t_ci
from .vocab import RANK_STATUSES
from .world import Scenario

__all__ = ["PAPER", "StrategySummary", "format_table", "paper_column", "paper_key", "run_bench",
           "summarise", "write_outputs"]


def _bench_execution(spec: StrategySpec) -> StrategySpec:
    if spec.execution is None and spec.horizon is None:  # a task pool's default is its own (pibt)
        return spec.model_copy(update={"execution": "reference"})
    return spec


def run_world(scenario: Scenario, specs: Sequence[StrategySpec], seed: int, trial: int = 0,
              runtime: Runtime | None = None) -> list[dict[str, Any]]:
    """All strategies on one world (distances computed once), one :meth:`EpisodeRecord.to_row` each;
    ``runtime``: LLM cache/records."""
    from .execution.run import run_strategy, shared_distances

    dist = shared_distances(scenario, specs)
    rows = []
    for spec in specs:
        res = run_strategy(scenario, _bench_execution(spec), seed=seed, trial=trial, distances=dist,
                           runtime=runtime)
        rows.append(res.to_row())
    return rows


def _generated_chunk(args: tuple[str, list[str], int, list[int]],
                     runtime: Runtime | None = None) -> list[dict[str, Any]]:
    gen_json, spec_json, seed, indices = args
    gen = GeneratorSpec.model_validate_json(gen_json)
    specs = [StrategySpec.model_validate_json(s) for s in spec_json]
    rows: list[dict[str, Any]] = []
    for i in indices:
        sc, _ = generate_one(gen, seed, i)
        rows.extend(run_world(sc, specs, seed=_episode_seed(seed, i), runtime=runtime))
    return rows


def _scenario_chunk(args: tuple[list[dict[str, Any]], list[str], int, list[int]],
                    runtime: Runtime | None = None) -> list[dict[str, Any]]:
    scen_dicts, spec_json, seed, indices = args
    specs = [StrategySpec.model_validate_json(s) for s in spec_json]
    rows: list[dict[str, Any]] = []
    for d, i in zip(scen_dicts, indices, strict=True):
        sc = Scenario.from_dict(d, name=d.get("name", f"w{i:05d}"))
        rows.extend(run_world(sc, specs, seed=_episode_seed(seed, i), runtime=runtime))
    return rows


def _episode_seed(seed: int, index: int) -> int:
    """Seed of the stochastic policies on world ``index`` (independent of worker layout)."""
    ss = np.random.SeedSequence([int(seed), int(index), 1])
    return int(ss.generate_state(1)[0])


def default_workers() -> int:
    return max(1, min(os.cpu_count() or 1, 8))


def unique_names(specs: Sequence[StrategySpec]) -> None:
    """Raise :class:`InputError` if two strategies share a display name (their rows would merge)."""
    seen: set[str] = set()
    for spec in specs:
        if spec.display_name in seen:
            raise InputError(f"two strategies are named {spec.display_name!r}; give each a distinct name")
        seen.add(spec.display_name)


def run_bench(
    specs: Sequence[StrategySpec],
    *,
    generator: GeneratorSpec | None = None,
    worlds: int = 100,
    seed: int = 0,
    scenarios: Sequence[Scenario] | None = None,
    workers: int | None = None,
    progress: Callable[[int], None] | None = None,
    runtime: Runtime | None = None,
) -> list[dict[str, Any]]:
    """Episode rows of every strategy on every world, in world order.

    Worlds come from ``generator`` (``worlds`` of them, seed ``seed``) or from
    ``scenarios``. CPU-bound work is spread over ``workers`` processes
    (default: the machine's cores) by the experiment runner's executors
    (:mod:`goalassign.experiment.executors`); LLM strategies run in-process.
    ``runtime`` says where LLM strategies cache and record (see :class:`Runtime`).
    """
    unique_names(specs)
    workers = workers or default_workers()
    spec_json = [s.model_dump_json() for s in specs]
    if scenarios is not None:
        n = len(scenarios)
    else:
        n = worlds
        generator = generator or GeneratorSpec()
    chunk = max(1, min(200, n // (workers * 4) or 1))
    batches = [list(range(s, min(n, s + chunk))) for s in range(0, n, chunk)]
    jobs: list[Any]
    fn: Callable[[Any], list[dict[str, Any]]]
    if scenarios is not None:
        dicts = [dict(sc.to_dict(), name=sc.name or f"w{i:05d}") for i, sc in enumerate(scenarios)]
        jobs = [([dicts[i] for i in b], spec_json, seed, b) for b in batches]
        fn = _scenario_chunk
    else:
        assert generator is not None
        jobs = [(generator.model_dump_json(), spec_json, seed, b) for b in batches]
        fn = _generated_chunk
    if runtime is not None:
        fn = partial(fn, runtime=runtime)
    # LLM strategies run in-process: they share this process's cache and records.
    in_process = workers == 1 or any(s.policy == "llm" for s in specs) or len(jobs) == 1
    ex: Executor = InlineExecutor() if in_process else ProcessExecutor(workers)
    got: dict[int, list[dict[str, Any]]] = {}

    def _handle(item: Done | Lost) -> None:
        if isinstance(item, Lost):
            raise item.error  # e.g. a GenerationError in a worker: the caller's one-line error
        got[item.tag] = item.value
        if progress:
            progress(len(batches[item.tag]))

    try:
        for i, job in enumerate(jobs):
            ex.submit(fn, job, i)
        drive([ex], _handle, until=lambda: len(got) == len(jobs))
    finally:
        ex.stop()
    return [row for i in range(len(jobs)) for row in got[i]]


@dataclass
class StrategySummary:
    name: str
    column: str
    paper: float | None
    static: dict[str, Any]
    executed: dict[str, Any]
    gap: dict[str, Any]
    failures: int
    collisions: int
    episodes: int
    per_agents: dict[int, float]
    mean_makespan: float
    extra: dict[str, float]

    def as_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "column": self.column,
            "paper": self.paper,
            "mean_makespan": self.mean_makespan,
            "static": self.static,
            "executed": self.executed,
            "gap_to_optimal": self.gap,
            "failures": self.failures,
            "collisions": self.collisions,
            "episodes": self.episodes,
            "mean_by_agents": {str(k): v for k, v in self.per_agents.items()},
            **self.extra,
        }


def summarise(
    rows: Iterable[dict[str, Any]], specs: Sequence[StrategySpec], *, paper_worlds: bool = True
) -> list[StrategySummary]:
    """Per-strategy summary: static and executed means with 95% CIs, paired gap to optimal.

    ``paper_worlds`` says whether the worlds follow the paper's distribution; only
    then is the paper's number put beside a row.
    """
    unique_names(specs)
    rows = list(rows)
    out = []
    for spec in specs:
        name = spec.display_name
        mine = [r for r in rows if r["strategy"] == name]
        scored_on = scoring(spec)
        column = scored_on.column
        static_vals = [scored_value(r, "static") for r in mine]
        exec_vals = [scored_value(r, "executed") for r in mine]
        scored = [scored_on.value(r) for r in mine]
        gaps = [s - r["optimal_makespan"] for s, r in zip(scored, mine, strict=True) if r["optimal_makespan"] is not None]
        per_k: dict[int, list[float]] = {}
        for s, r in zip(scored, mine, strict=True):
            per_k.setdefault(int(r["agents"]), []).append(s)
        extra: dict[str, float] = {}
        for field in ("calls", "prompt_tokens", "completion_tokens", "messages", "auction_messages", "auction_rounds",
                      *(f"status_{st}" for st in RANK_STATUSES), "cache_hits", "retries", "errors", "cost_usd"):
            vals = [float(r[field]) for r in mine if r.get(field) is not None]
            if vals:
                extra[field] = sum(vals)
        sci, eci, gci = t_ci(static_vals), t_ci(exec_vals), t_ci(gaps)
        out.append(
            StrategySummary(
                name=name,
                column=column,
                paper=scored_on.paper if paper_worlds else None,
                static=sci.as_dict(),
                executed=eci.as_dict(),
                gap=gci.as_dict(),
                failures=sum(1 for r in mine if r["failed"]),
                collisions=sum(int(r["collisions"]) for r in mine),
                episodes=len(mine),
                per_agents={k: float(np.mean(v)) for k, v in sorted(per_k.items())},
                mean_makespan=float(np.mean(scored)) if scored else float("nan"),
                extra=extra,
            )
        )
    return out


def format_table(summaries: Sequence[StrategySummary]) -> str:
    """Plain-text table: the column the paper used is marked with *."""
    ks = sorted({k for s in summaries for k in s.per_agents})
    # Message-passing strategies (restricted information) report mean messages and rounds per episode.
    comm = [f for f in ("messages", "auction_messages", "auction_rounds") if any(f in s.extra for s in summaries)]
    head = (["strategy", "static", "executed", "gap to opt", "paper", "fail"]
            + [f"{f}/ep" for f in comm] + [f"k={k}" for k in ks])
    lines = []
    for s in summaries:
        st = _fmt(s.static) + ("*" if s.column == "static" else "")
        ex = _fmt(s.executed) + ("*" if s.column != "static" else "")
        lines.append(
            [s.name, st, ex, _fmt(s.gap), f"{s.paper:.2f}" if s.paper is not None else "-", str(s.failures)]
            + [f"{s.extra[f] / max(1, s.episodes):.1f}" if f in s.extra else "-" for f in comm]
            + [f"{s.per_agents[k]:.2f}" if k in s.per_agents else "-" for k in ks]
        )
    widths = [max(len(r[i]) for r in [head, *lines]) for i in range(len(head))]
    fmt_row = lambda r: "  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths, strict=True)))  # noqa: E731
    sep = "  ".join("-" * w for w in widths)
    body = [fmt_row(head), sep, *(fmt_row(r) for r in lines)]
    body.append("* the column this strategy is scored on (the paper's, where a paper number stands beside it); "
                "± is the 95% CI half-width; "
                "k=N: mean of that column by number of agents.")
    body.extend(llm_usage_lines(summaries))
    return "\n".join(body)


def llm_usage_lines(summaries: Sequence[StrategySummary]) -> list[str]:
    """One line per LLM strategy: calls, cache hits, tokens, answer statuses, estimated cost."""
    out = []
    for s in summaries:
        x = s.extra
        if "prompt_tokens" not in x:
            continue
        cost = f", est. ${x['cost_usd']:.4f}" if "cost_usd" in x else ", cost unknown (no price for the model)"
        out.append(
            f"{s.name}: {int(x.get('calls', 0))} model calls, {int(x.get('cache_hits', 0))} cache hits, "
            f"{int(x.get('retries', 0))} retries; {int(x['prompt_tokens'])} prompt + "
            f"{int(x.get('completion_tokens', 0))} completion tokens{cost}; answers "
            + " / ".join(f"{int(x.get(f'status_{st}', 0))} {st}" for st in RANK_STATUSES)
        )
    return out


def _fmt(ci: dict[str, Any]) -> str:
    if not ci["n"]:
        return "-"
    return f"{ci['mean']:.2f} ± {(ci['ci_high'] - ci['ci_low']) / 2:.2f}"


def write_outputs(out: Path, rows: Sequence[dict[str, Any]], summaries: Sequence[StrategySummary]) -> None:
    """``episodes.csv`` and ``summary.json`` in ``out`` (written atomically)."""
    import csv

    out.mkdir(parents=True, exist_ok=True)
    fields: list[str] = []
    for r in rows:
        for key in r:
            if key not in fields:
                fields.append(key)
    with atomic_path(out / "episodes.csv") as tmp, tmp.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=fields)
        w.writeheader()
        w.writerows(rows)
    write_atomic(out / "summary.json", json.dumps({"strategies": [s.as_dict() for s in summaries]}, indent=2) + "\n")
