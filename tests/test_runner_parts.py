"""The pieces of a run (goalassign.experiment.runner): planning the episodes, the notes and the closing lines.

Real experiments, real generated worlds and real plans (resolve_plan); no store or executor is
needed, because these pieces take what the store already has as plain keys.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from goalassign.errors import InputError
from goalassign.experiment.config import parse_experiment, resolve_plan
from goalassign.experiment.runner import (
    EpisodePlan,
    RunSummary,
    active_strategies,
    build_worlds,
    episode_seed,
    finished_lines,
    plan_episodes,
    runs_on,
    subset_notes,
)

#: Greedy and Random (classical: one CPU task per world and trial), Optimal on the first 2 worlds, an
#: LLM row swapped (no H_NOPE here) onto a dead endpoint on worlds w00001 and w00003, one LLM row skipped.
EXPERIMENT = {
    "worlds": {"preset": "paper", "count": 4, "seed": 3},
    "strategies": [
        {"name": "greedy", "policy": "greedy"},
        {"name": "random", "policy": "random", "execution": "reference"},
        {"name": "optimal", "policy": "optimal", "worlds": 2},
        {"name": "llm", "policy": "llm", "backend": "openai", "base_url": "http://127.0.0.1:9/v1", "model": "m",
         "requires_env": ["H_NOPE"],
         "fallback": {"action": "swap", "subset": ["w00001", "w00003"], "set": {"model": "m2"}}},
        {"name": "skipped", "policy": "llm", "backend": "openai", "base_url": "http://127.0.0.1:9/v1", "model": "m",
         "requires_env": ["H_NOPE"], "fallback": {"action": "skip"}},
    ],
    "trials": 2,
    "seed": 11,
}


def _plan(done: dict[tuple[str, str, int], int | None], *, full: bool = False,
          trials: int = 2) -> tuple[EpisodePlan, list[str]]:
    exp = parse_experiment({**EXPERIMENT, "trials": trials})
    plan = resolve_plan(exp, full=full, env={})
    worlds = build_worlds(exp)
    return plan_episodes(exp, active_strategies(plan), worlds, done, Path("out")), [w.wid for w in worlds]


def test_plan_every_episode_once() -> None:
    ep, wids = _plan({})
    assert wids == ["w00000", "w00001", "w00002", "w00003"]
    # greedy and random on 4 worlds, optimal on 2, llm on 2; x 2 trials; the skipped row plans nothing.
    assert ep.planned == (4 + 4 + 2 + 2) * 2 == len(set(ep.keys))
    assert ep.skipped == 0 and ep.pending == ep.planned
    assert not any(name == "skipped" for _, name, _ in ep.keys)
    # One CPU task per (world, trial), holding that world's classical episodes with the episode seed.
    assert len(ep.cpu_jobs) == 8
    data, index, todo, specs, steps = ep.cpu_jobs[0]
    assert data["name"] == "w00000" and index == 0 and not steps  # record_steps "llm": classical rows record none
    assert todo == [(n, 0, episode_seed(11, 0, 0)) for n in ("greedy", "random", "optimal")]
    assert len(specs) == 3
    assert [n for n, _, _ in ep.cpu_jobs[4][2]] == ["greedy", "random"]  # w00002 trial 0: past optimal's 2 worlds
    # LLM episodes world by world (trials inside a world), on the fallback subset only, with the same seeds.
    assert [(e.world.wid, e.trial) for e in ep.llm_jobs] == [("w00001", 0), ("w00001", 1),
                                                             ("w00003", 0), ("w00003", 1)]
    assert all(e.spec.model == "m2" and e.seed == episode_seed(11, int(e.world.wid[1:]), e.trial)
               for e in ep.llm_jobs)
    job = ep.llm_jobs[0].job(True, runtime=None)  # type: ignore[arg-type]
    assert job[1:5] == ("w00001", ep.llm_jobs[0].spec.model_dump_json(), 0, episode_seed(11, 1, 0)) and job[5]


def test_plan_skips_what_the_store_has() -> None:
    full, _ = _plan({})
    seed = episode_seed(11, 1, 1)
    done: dict[tuple[str, str, int], int | None] = {
        ("w00001", "greedy", 1): seed, ("w00001", "random", 1): None,  # None: a store from before seeds were kept
        ("w00001", "optimal", 1): seed, ("w00003", "llm", 0): episode_seed(11, 3, 0),
        ("w00009", "greedy", 0): 1,  # not planned: ignored
    }
    ep, _ = _plan(done)
    assert ep.keys == full.keys and ep.planned == full.planned
    assert ep.skipped == 4 and ep.pending == full.pending - 4
    assert all((job[0]["name"], t) != ("w00001", 1) for job in ep.cpu_jobs for _, t, _ in job[2])
    assert len(ep.cpu_jobs) == 7  # the task of w00001 trial 1 had nothing left
    assert ("w00003", 0) not in [(e.world.wid, e.trial) for e in ep.llm_jobs] and len(ep.llm_jobs) == 3


def test_plan_refuses_a_stored_episode_with_another_seed() -> None:
    with pytest.raises(InputError, match=r"episode w00002/random/trial 1 was run with another policy seed"):
        _plan({("w00002", "random", 1): episode_seed(11, 2, 1) + 1})


def test_full_lifts_limits() -> None:
    ep, _ = _plan({}, full=True, trials=1)
    assert ep.planned == 4 * 4 and len(ep.llm_jobs) == 4


def test_runs_on_and_subset_notes() -> None:
    exp = parse_experiment(EXPERIMENT)
    plan = resolve_plan(exp, env={})
    worlds = build_worlds(exp)
    by_name = {ps.name: ps for ps in plan.strategies}
    assert [runs_on(by_name["optimal"], pos, w.wid) for pos, w in enumerate(worlds)] == [True, True, False, False]
    assert [runs_on(by_name["llm"], pos, w.wid) for pos, w in enumerate(worlds)] == [False, True, False, True]
    active = active_strategies(plan)
    assert [ps.name for ps in active] == ["greedy", "random", "optimal", "llm"]
    assert subset_notes(active, worlds, False) == [
        "note: subset: 'optimal' run on the first 2 (2 of 4 worlds); --full runs all",
        "note: subset: 'llm' run on w00001, w00003 (2 of 4 worlds); --full runs all",
    ]
    assert subset_notes(active, worlds, True)[0] == "note: subset: 'optimal' run on the first 2 (2 of 4 worlds)"


def test_subset_notes_group_rows_and_cut_long_lists() -> None:
    ids = [f"w{i:05d}" for i in range(1, 13)]
    strategies = [{"name": n, "policy": "llm", "backend": "openai", "base_url": "http://127.0.0.1:9/v1",
                   "requires_env": ["H_NOPE"], "fallback": {"subset": ids, "set": {"model": "m2"}}}
                  for n in ("a", "b")]
    exp = parse_experiment({"worlds": {"preset": "paper", "count": 14, "seed": 3}, "strategies": strategies})
    plan = resolve_plan(exp, env={})
    lines = subset_notes(active_strategies(plan), build_worlds(exp), False)
    assert lines == ["note: subset: 'a', 'b' run on " + ", ".join(ids[:10]) + " ... (12 of 14 worlds); "
                     "--full runs all"]


def test_finished_lines() -> None:
    s = RunSummary(Path("out"), planned=10, skipped=3, written=5, seconds=1.26)
    assert finished_lines(s, 8) == ["finished: 5 episodes written in 1.3s (8 of 10 stored)"]
    assert finished_lines(s, 10) == ["finished: 5 episodes written in 1.3s (10 of 10 stored, 2 by another run "
                                     "meanwhile)"]
    s.errors += ["w00001/llm: cannot reach http://bob:s3cret@h:1/v1", "second"]
    s.interrupted = True
    assert finished_lines(s, 8) == [
        "interrupted: 5 episodes written in 1.3s (8 of 10 stored), 2 errors (first: w00001/llm: cannot reach "
        "http://***@h:1/v1)",
        "interrupted: finished episodes are kept; run the same command again to resume",
    ]
