"""The paper's LLM condition, exactly: the reference answer readers in whole episodes (issue 18).

A scripted model server on 127.0.0.1 answers every ranking call through the real
openai SDK, in one of the answer forms the audit lists (curly letters, labels,
trailing prose, no fence, cut off, lower case, duplicates, partial lists, goals
already taken, and the LLaVA reader's own cases), chosen by a hash of what the
prompt shows (agent, cell, free goals). Each episode is then replayed by a plain
reimplementation written here, independent of goalassign's readers, protocol
and step rules: the reference code's reading of an answer, its
``resolve_conflicts`` loop, its BFS move choice, its collision loop and its goal
claiming. Both must agree world by world on every paper world of the sample,
rank every step and rank once, for ``answers: reference`` and
``reference-ollama``. A random fallback is compared by the goal the episode
recorded: the replay takes that goal, after checking that the reference would
have fallen back there too. A second server counts requests: two rows on one
world and two trials are four independent sets of calls.
"""

from __future__ import annotations

import hashlib
import json
import re
from collections.abc import Iterator
from http.server import BaseHTTPRequestHandler
from pathlib import Path
from typing import Any

import pytest

import goalassign as ga
from fakeopenai import ScriptedServer, completion, send
from goalassign.execution.options import EpisodeOptions
from goalassign.execution.run import run_episode
from goalassign.llm.callrecord import ModelCall
from goalassign.policies import make_policy
from goalassign.runtime import Runtime
from goalassign.world import goal_index, goal_label
from oracles import read_table

N_WORLDS = 100
#: Ranking every step asks about 15 times the calls of ranking once (some 200 s for all 100 worlds on the 2-core
#: machine, per reader): the every-step cases replay the first 30 worlds, the rank-once cases all of them.
N_EVERY_STEP = 30
MAX_STEPS = 100
_WHO = re.compile(r"You are agent (\d+)")
_WHERE = re.compile(r"- Your position: \((\d+), (\d+)\)\.")

# ---------------------------------------------------------------------------- the scripted answers

FORMS = ("clean", "curly", "labels", "prose after", "no fence", "cut off", "lower", "duplicates", "partial",
         "taken", "upper fence", "line break", "capital key", "string", "reasoning null", "two fences",
         "brace in prose")


def _fence(obj: dict[str, Any]) -> str:
    return f"Let me count the steps.\n```json\n{json.dumps(obj)}\n```\nThat is all."


def scripted(agent: int, cell: tuple[int, int], free: list[str], mine: list[int], salt: str) -> str:
    """The answer to agent ``agent`` at ``cell`` with ``free`` goals (its distances ``mine``): a form chosen by
    a hash, half of the time a clean one, over the agent's own nearest-first order."""
    h = int(hashlib.sha256(f"{salt}|{agent}|{cell}|{','.join(free)}".encode()).hexdigest(), 16)
    order = [lab for _, lab in sorted(zip(mine, free, strict=True))]
    form = FORMS[(h >> 8) % len(FORMS)] if h % 2 else "clean"
    gone = [lab for lab in "ABCDEF" if lab not in free]
    obj: dict[str, Any] = {"reasoning": "by distance", "explanation": f"{order[0]} is nearest", "ranking": order}
    if form == "curly":
        return "```json\n" + json.dumps(obj).replace(f'"{order[0]}"', f"\u201c{order[0]}\u201d") + "\n```"
    if form == "labels":
        obj["ranking"] = [f"Goal {lab}" for lab in order]
    elif form == "prose after":
        return json.dumps(obj) + "\nI hope this helps the team."
    elif form == "no fence":
        return "My answer: " + json.dumps(obj)
    elif form == "cut off":
        return _fence(obj)[: len(_fence(obj)) // 2]
    elif form == "lower":
        obj["ranking"] = [lab.lower() for lab in order]
    elif form == "duplicates":
        obj["ranking"] = [order[0], order[0], *order]
    elif form == "partial":
        obj["ranking"] = order[: 1 + (h >> 16) % len(order)]
    elif form == "taken":
        obj["ranking"] = gone[:2] + order[1:]
    elif form == "upper fence":
        return _fence(obj).replace("```json", "```JSON")
    elif form == "line break":
        return _fence(obj).replace('"by distance"', '"by\ndistance"')
    elif form == "capital key":
        obj = {"Reasoning": "r", "Ranking": order}
    elif form == "string":
        obj["ranking"] = ", ".join(order)
    elif form == "reasoning null":
        obj["reasoning"] = None
    elif form == "two fences":
        return _fence({"note": "first a plan"}) + "\n" + _fence(obj)
    elif form == "brace in prose":
        return "Agents {1, 2} compete. " + json.dumps(obj)
    return _fence(obj)


class ScriptServer(ScriptedServer):
    """Answers each ranking call with :func:`scripted`, read from the prompt; counts the requests."""

    def __init__(self, salt: str = "") -> None:
        self.salt = salt
        self.requests = 0
        self.bodies: list[dict[str, Any]] = []
        super().__init__()

    def answer(self, handler: BaseHTTPRequestHandler, body: dict[str, Any], text: str) -> None:
        me, free, mine, _ = read_table(text)
        who, where = _WHO.search(text), _WHERE.search(text)
        assert who is not None and where is not None and int(who.group(1)) == me
        content = scripted(me, (int(where.group(1)), int(where.group(2))), free, mine, self.salt)
        with self.lock:
            self.requests += 1
            self.bodies.append(body)
        send(handler, 200, completion(content, body.get("model"), 900, 60))


# ---------------------------------------------------------------------------- the plain reimplementation

_REF_FENCE = re.compile(r"```json\s*(\{.*?\})\s*```", re.DOTALL)


def reference_reading(text: str, ollama: bool) -> list[str]:
    """The reference code's parse_ranking_response: the ranking's string items, stripped and upper-cased."""
    try:
        if ollama:
            text = text.strip().lower()
            m = _REF_FENCE.search(text)
            raw = re.sub(r"\s+", " ", (m.group(1) if m else text).replace("\n", " ").replace("\r", " ").strip())
        else:
            m = _REF_FENCE.search(text)
            raw = m.group(1) if m else text[text.index("{"):]
        parsed = json.loads(raw)
        parsed.get("reasoning", "").strip()
        parsed.get("explanation", "").strip()
        return [g.strip().upper() for g in parsed.get("ranking", []) if isinstance(g, str)]
    except Exception:
        return []


def resolve_conflicts(rankings: list[list[str]], active: list[bool]) -> list[str | None]:
    """The reference code's resolve_conflicts, as it is: losers move down their lists until no conflict."""
    final: list[str | None] = [r[0] if r else None for r in rankings]
    pos = [0] * len(rankings)
    while True:
        by_goal: dict[str, list[int]] = {}
        for i, g in enumerate(final):
            if active[i] and g:
                by_goal.setdefault(g, []).append(i)
        if not any(len(v) > 1 for v in by_goal.values()):
            return final
        for agents in by_goal.values():
            for loser in sorted(agents)[1:]:
                pos[loser] += 1
                final[loser] = rankings[loser][pos[loser]] if pos[loser] < len(rankings[loser]) else None


class Replay:
    """One episode by the reference code's rules (agents_rank_priority_bfs / agent_rank_once_bfs)."""

    def __init__(self, world: ga.Scenario, dist: ga.Distances, salt: str, ollama: bool,
                 recorded: dict[tuple[int, int], ModelCall]) -> None:
        self.w, self.fields, self.salt, self.ollama, self.recorded = world, dist.fields.tolist(), salt, ollama, recorded
        self.n = world.size
        self.blocked = world.obstacles.tolist()
        self.goals: list[tuple[int, int] | None] = [(int(r), int(c)) for r, c in world.goals.tolist()]
        self.pos: list[tuple[int, int] | None] = [(int(r), int(c)) for r, c in world.agents.tolist()]
        self.rankings: list[list[str]] = [[] for _ in range(world.k)]
        self.fallbacks = self.partials = 0

    def letters(self) -> list[str]:
        return [goal_label(g) for g, cell in enumerate(self.goals) if cell is not None]

    def rank(self, t: int, active: list[bool]) -> list[str | None]:
        free = self.letters()
        for i in range(self.w.k):
            if not active[i]:
                continue
            r, c = self.pos[i]  # type: ignore[misc]
            mine = [self.fields[goal_index(lab)][r][c] for lab in free]
            raw = reference_reading(scripted(i + 1, (r, c), free, mine, self.salt), self.ollama)
            kept: list[str] = []
            for lab in raw:
                if lab in free and lab not in kept:
                    kept.append(lab)
            call = self.recorded[(t, i)]
            if not kept:  # the reference's random.choice: take the goal the episode recorded
                assert call.status == "fallback" and len(call.ranking) == 1 and call.ranking[0] in free, call
                kept = list(call.ranking)
                self.fallbacks += 1
            else:
                assert list(call.ranking) == kept, (t, i, call.ranking, kept)
                assert call.status == ("ok" if len(kept) == len(free) else "partial")
                self.partials += len(kept) < len(free)
            self.rankings[i] = kept
        return resolve_conflicts(self.rankings, active)

    def move(self, i: int, target: str | None) -> tuple[int, int] | None:
        """select_direction_opt: the valid neighbour with the smallest BFS distance (ties up, down, left,
        right); None without a target, with a claimed one, or with no neighbour from which it is reachable."""
        if target is None or self.goals[goal_index(target)] is None:
            return None
        field = self.fields[goal_index(target)]
        r, c = self.pos[i]  # type: ignore[misc]
        best, best_d = None, float("inf")
        for dr, dc in ((1, 0), (-1, 0), (0, -1), (0, 1)):
            rr, cc = r + dr, c + dc
            if not (0 <= rr < self.n and 0 <= cc < self.n) or self.blocked[rr][cc] or (rr, cc) in self.pos:
                continue
            d = field[rr][cc]
            if d >= 0 and d < best_d:
                best, best_d = (rr, cc), d
        return best

    def run(self, once: bool) -> tuple[Any, ...]:
        k = self.w.k
        active = [True] * k
        arrivals: list[int | None] = [None] * k
        finished_on: list[int | None] = [None] * k
        targets = self.rank(0, active) if once else [None] * k
        step = collisions = 0
        while any(active) and step < MAX_STEPS:
            if not once:
                targets = self.rank(step, active)
            new = list(self.pos)
            for i in range(k):
                if active[i]:
                    new[i] = self.move(i, targets[i]) or self.pos[i]
            for i in range(k):
                for j in range(i + 1, k):
                    if new[i] == new[j] and self.pos[i] is not None and self.pos[j] is not None:
                        collisions += 1
                        new[j] = self.pos[j]
            self.pos = new
            step += 1
            for i in range(k):
                if active[i] and self.pos[i] in self.goals:
                    g = self.goals.index(self.pos[i])
                    active[i], arrivals[i], finished_on[i] = False, step, g
                    self.goals[g] = None
                    self.pos[i] = None
        return step, any(active), collisions, arrivals, finished_on


# ---------------------------------------------------------------------------- the tests


@pytest.fixture(scope="module")
def worlds() -> list[tuple[ga.Scenario, ga.Distances]]:
    return [(w, ga.Distances(w)) for w in ga.generate("paper", count=N_WORLDS, seed=18).scenarios]


@pytest.fixture(scope="module")
def server() -> Iterator[ScriptServer]:
    s = ScriptServer("paper")
    yield s
    s.close()


def outcome(res: ga.EpisodeResult) -> tuple[Any, ...]:
    return res.makespan, res.failed, res.collisions, list(res.arrivals), list(res.finished_on)


@pytest.mark.parametrize("answers", ["reference", "reference-ollama"])
@pytest.mark.parametrize("ranking", [pytest.param("every-step", marks=pytest.mark.slow), "once"])
def test_the_episode_is_the_reference_codes(server: ScriptServer, worlds: Any, answers: str, ranking: str) -> None:
    spec = ga.StrategySpec(policy="llm", base_url=server.url, model="scripted", answers=answers, ranking=ranking,
                           distances=True, image=False, concurrency=4, max_retries=0)
    totals = {"fallback": 0, "partial": 0, "failed": 0, "calls": 0}
    policy = make_policy(spec, Runtime(use_cache=False))  # one policy (one client) for every world, as a run has
    try:
        for w, d in worlds[:N_EVERY_STEP] if ranking == "every-step" else worlds:
            check_world(policy, spec, w, d, server.salt, totals)
    finally:
        policy.close()
    # the sample exercises what it claims to: fallbacks, partial rankings and, under rank once, frozen agents
    assert totals["fallback"] > 20 and totals["partial"] > 5, totals
    if ranking == "once":
        assert totals["failed"] > 0, totals


def check_world(policy: Any, spec: ga.StrategySpec, w: ga.Scenario, d: ga.Distances, salt: str,
                totals: dict[str, int]) -> None:
    """One world: the episode, its replay by the reference code's rules, and the statuses, equal."""
    res = run_episode(w, policy, EpisodeOptions.from_spec(spec), distances=d)
    recorded = {(c.step, c.agent): c for c in res.calls}
    assert len(recorded) == len(res.calls) == res.stats["calls"] and res.stats["errors"] == 0
    replay = Replay(w, d, salt, spec.answers == "reference-ollama", recorded)
    want = replay.run(once=spec.ranking == "once")
    assert outcome(res) == want, (w.name, outcome(res), want)
    assert res.stats["status_fallback"] == replay.fallbacks and res.stats["status_partial"] == replay.partials
    totals["fallback"] += replay.fallbacks
    totals["partial"] += replay.partials
    totals["failed"] += int(res.failed)
    totals["calls"] += len(res.calls)


def test_the_reference_decoding_sends_no_seed_and_records_it(server: ScriptServer, worlds: Any) -> None:
    w, d = worlds[0]
    before = len(server.bodies)
    spec = ga.StrategySpec(policy="llm", base_url=server.url, model="scripted", answers="reference", ranking="once",
                           image=False, max_retries=0)
    res = ga.run_strategy(w, spec, distances=d, runtime=Runtime(use_cache=False))
    sent = server.bodies[before:]
    assert sent and all("seed" not in b and b["temperature"] == 1e-7 for b in sent)
    assert all(c.parameters["seed"] is None and isinstance(c.parameters["seed_not_sent"], int) for c in res.calls)
    llava = spec.model_copy(update={"temperature": "server-default", "answers": "reference-ollama"})
    before = len(server.bodies)
    ga.run_strategy(w, llava, distances=d, runtime=Runtime(use_cache=False))
    assert all("temperature" not in b and "seed" not in b for b in server.bodies[before:])


def test_two_rows_and_two_trials_are_four_independent_sets_of_calls(tmp_path: Path, worlds: Any) -> None:
    """Rank once and rank every step ask byte-identical prompts at t = 0; no row or trial reuses another's
    answer, and a rerun of the same row and trial reuses its own."""
    srv = ScriptServer("count")
    try:
        w, d = worlds[3]
        rows = [ga.StrategySpec(name=f"row {r}", policy="llm", base_url=srv.url, model="scripted",
                                answers="reference", ranking=r, image=False, max_retries=0)
                for r in ("once", "every-step")]
        rt = Runtime(cache_path=tmp_path / "cache.sqlite")
        runs = {(s.display_name, t): ga.run_strategy(w, s, trial=t, distances=d, runtime=rt)
                for s in rows for t in (0, 1)}
        assert len(runs) == 4 and all(r.stats["cache_hits"] == 0 for r in runs.values())
        assert srv.requests == sum(r.stats["calls"] for r in runs.values())
        asked = [json.dumps(b["messages"], sort_keys=True) for b in srv.bodies]
        assert len(set(asked)) < len(asked)  # byte-identical requests, each asked again
        n = srv.requests
        again = ga.run_strategy(w, rows[1], trial=1, distances=d, runtime=rt)
        assert srv.requests == n and again.stats["cache_hits"] == runs[("row every-step", 1)].stats["calls"]
        shared = [s.model_copy(update={"share_cache": True}) for s in rows]
        ga.run_strategy(w, shared[0], trial=0, distances=d, runtime=rt)
        n = srv.requests
        shared_rerun = ga.run_strategy(w, shared[0], trial=1, distances=d, runtime=rt)
        assert srv.requests == n and shared_rerun.stats["calls"] == 0  # share_cache: the trials share answers
    finally:
        srv.close()


def test_the_report_gives_per_trial_and_pooled_means(tmp_path: Path) -> None:
    """Two trials: the mean cell pools them (a world's trials averaged first) and shows each trial's mean."""
    from goalassign.experiment import Store, run_experiment
    from goalassign.report import compute_table, write_report
    from goalassign.scoring import scored_value

    exp = tmp_path / "e.yaml"
    exp.write_text("worlds: {preset: paper, count: 4, seed: 3}\ntrials: 2\nstrategies:\n"
                   "  - {name: Random, policy: random}\n  - {name: Greedy, policy: greedy}\n")
    run_experiment(exp, out=tmp_path / "out", executor="inline", progress=False)
    store = Store(tmp_path / "out")
    episodes = store.episodes()
    rows = {r.name: r for r in compute_table(store, n_boot=200)}
    for name, row in rows.items():
        mine = [e for e in episodes if e.strategy == name]
        per_trial = [sum(scored_value(e, row.column) for e in mine if e.trial == t) / 4 for t in (0, 1)]
        assert row.trial_means == pytest.approx(per_trial) and row.mean == pytest.approx(sum(per_trial) / 2)
    assert rows["Random"].trial_means[0] != rows["Random"].trial_means[1]  # each trial has its own seed
    write_report(tmp_path / "out", n_boot=200)
    md = (tmp_path / "out" / "report.md").read_text()
    cell = next(ln for ln in md.splitlines() if ln.startswith("| Random")).split("|")[2]
    assert "(trials: " + " / ".join(f"{m:.2f}" for m in rows["Random"].trial_means) + ")" in cell


def test_the_cli_takes_the_reference_options(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from clihelp import run_main
    from goalassign.world import save_scenario

    f = save_scenario(ga.generate("paper", count=1, seed=5).scenarios[0], tmp_path / "w.yaml")
    code, out, err = run_main(["simulate", str(f), "--strategy", "llm", "--dry-run", "--answers", "reference",
                               "--temperature", "server-default", "--share-cache", "--json"], capsys)
    assert code == 0, err
    code, _, err = run_main(["simulate", str(f), "--strategy", "llm", "--dry-run", "--temperature", "warm"], capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1 and "temperature" in err
    code, _, err = run_main(["simulate", str(f), "--strategy", "llm", "--answers", "strict"], capsys)
    assert code == 2 and "answers" in err
