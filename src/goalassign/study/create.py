"""``goalassign study create``: the study folder, its store, its images and its participant links.

A study folder holds

* ``study.sqlite``      the store (:mod:`goalassign.study.store`);
* ``study.yaml``        the study file as validated (every default written out);
* ``participants.csv``  participant, condition, token, url: the links to send out;
* ``admin.txt``         the admin page's address (its token is separate from every participant's);
* ``join.txt``          the single study link (``/join/SECRET``) to give a recruitment platform;
* ``images/WORLD.png``  the paper-style image of each world (what an LLM agent sees at t=0).

The files that hold tokens (``study.sqlite``, ``participants.csv``, ``admin.txt``,
``join.txt``) are created with mode 0600.

Attention-check worlds (``attention_worlds: N``) are small worlds in which every
agent stands next to its own goal and at least three steps from every other one:
the best answer is obvious, and it is stored with the world. They are mixed into
each participant's order at seeded positions (never first) and never scored.

Counterbalancing: conditions are dealt to participants in equal numbers (a
seeded shuffle), and each participant's world order is a seeded permutation;
both are recorded in the store.
"""

from __future__ import annotations

import csv
import io
import json
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from ..errors import InputError
from ..fileio import read_text, write_atomic, write_error
from ..generate import PRESETS, generate_one
from ..world import Scenario
from .config import MAX_AGENTS, MAX_WORLDS, StudyConfig
from .store import PRACTICE, STUDY_DB, StudyStore, new_token

#: Index of the practice world in the generator's stream (beyond any study's worlds).
PRACTICE_INDEX = 1_000_001
#: Largest consent text, in bytes.
MAX_CONSENT = 100_000
#: Side of an attention-check world, and its number of agents.
ATTENTION_SIZE, ATTENTION_AGENTS = 8, 3


@dataclass(frozen=True)
class CreatedStudy:
    folder: Path
    participants_csv: Path
    admin_url: str
    join_url: str
    participants: int
    tasks: int
    worlds: int


def study_worlds(cfg: StudyConfig) -> list[Scenario]:
    """The study's scored worlds, in order (ids as in experiment files)."""
    from ..experiment.runner import world_refs

    out = [Scenario.from_dict(ref.data, name=ref.wid) for ref in world_refs(cfg.worlds)]
    if not out:
        raise InputError("worlds: the study has no worlds")
    if len(out) > MAX_WORLDS:
        raise InputError(f"worlds: {len(out)} worlds; a study shows at most {MAX_WORLDS} to each participant")
    for sc in out:
        if sc.k > MAX_AGENTS:
            raise InputError(f"world {sc.name}: {sc.k} agents; a study world has at most {MAX_AGENTS}")
        if sc.events:  # the study pages show one fixed world: a participant would never see the events
            raise InputError(f"world {sc.name}: {len(sc.events)} event(s); a study shows static worlds only")
    return out


def practice_world(cfg: StudyConfig) -> Scenario:
    """A small world from the study's distribution (3 agents), never scored."""
    spec = cfg.worlds.generator() if cfg.worlds.preset is not None else PRESETS["paper"]
    k = min(3, spec.agents[1])
    spec = spec.model_copy(update={"agents": (k, k)})
    sc, _ = generate_one(spec, cfg.seed, PRACTICE_INDEX)
    return Scenario(sc.size, sc.agents, sc.goals, sc.obstacles, PRACTICE, {"practice": True})


def attention_world(cfg: StudyConfig, index: int) -> Scenario:
    """Attention-check world ``index`` (1-based): each agent is next to its own goal, three or more
    steps from the others; ``meta["correct"]`` is the one best assignment ``{"1": "C", ...}``."""
    from ..world import goal_label

    rng = np.random.default_rng([cfg.seed, 13, index])
    rows = [1 + 3 * i for i in range(ATTENTION_AGENTS)]
    agents, goals = [], []
    for r in rows:
        c = int(rng.integers(0, ATTENTION_SIZE - 1))
        agents.append([r, c])
        goals.append([r, c + 1])
    perm = [int(i) for i in rng.permutation(ATTENTION_AGENTS)]
    if perm == sorted(perm):  # never the identity: typing A, B, C in order must not pass by chance
        perm = perm[1:] + perm[:1]
    order = [goals[i] for i in perm]  # goal letter j is the goal of agent perm[j]
    correct = {str(perm[j] + 1): goal_label(j) for j in range(ATTENTION_AGENTS)}
    return Scenario.from_dict({"size": ATTENTION_SIZE, "agents": agents, "goals": order, "obstacles": [],
                               "meta": {"attention": True, "correct": dict(sorted(correct.items()))}},
                              name=f"attention-{index}")


def read_consent(cfg: StudyConfig) -> str | None:
    """The consent file's Markdown text (one-line error if it cannot be read), or None."""
    if not cfg.consent:
        return None
    text = read_text(cfg.consent, limit=MAX_CONSENT)
    if not text.strip():
        raise InputError("the consent file is empty", cfg.consent)
    return text


def write_private(path: Path, text: str) -> Path:
    """Write ``text`` atomically to ``path`` with mode 0600 (files that hold tokens or platform ids)."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        fd = os.open(tmp, os.O_CREAT | os.O_TRUNC | os.O_WRONLY, 0o600)
        with os.fdopen(fd, "w", encoding="utf-8", newline="") as fh:
            fh.write(text)
        os.chmod(tmp, 0o600)
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise write_error(exc, path) from None
    return path


def _conditions(cfg: StudyConfig) -> list[str]:
    names = [c.name for c in cfg.conditions]
    dealt = [names[i % len(names)] for i in range(cfg.participants)]
    rng = np.random.default_rng([cfg.seed, 7])
    return [dealt[i] for i in rng.permutation(len(dealt))]


def _order(cfg: StudyConfig, index: int, n: int) -> list[int]:
    if not cfg.shuffle_worlds:
        return list(range(n))
    return [int(i) for i in np.random.default_rng([cfg.seed, 11, index]).permutation(n)]


#: One task row before it is stored: (world, agent or None in planner mode, team, kind: 0 scored, 1 practice,
#: 2 attention check).
_TaskRow = tuple[str, int | None, str, int]


@dataclass(frozen=True)
class _Roster:
    """The participants as dealt: ids, conditions, link tokens, world orders (indices) and teams."""

    pids: list[str]
    conds: list[str]
    tokens: list[str]
    orders: list[list[int]]
    teams: dict[str, list[str]]


def create_study(cfg: StudyConfig, out: str | Path, *, force_base_url: str | None = None) -> CreatedStudy:
    """Create the study folder ``out`` (refused if it already holds a study)."""
    folder = Path(out)
    if folder.exists() and not folder.is_dir():
        raise InputError("not a folder; choose a new --out", folder)
    if (folder / STUDY_DB).exists():
        raise InputError("already holds a study; choose a new --out", folder)
    if force_base_url:
        cfg = cfg.model_copy(update={"base_url": force_base_url})
    worlds = study_worlds(cfg)
    consent = read_consent(cfg)
    practice = practice_world(cfg) if cfg.practice else None
    checks = [attention_world(cfg, i + 1) for i in range(cfg.attention_worlds)]
    roster = _roster(cfg, len(worlds))
    tasks = _tasks(cfg, roster, worlds, practice)
    _mix_attention(cfg, roster, checks, tasks)
    _write_images(folder, ([practice] if practice is not None else []) + worlds + checks)
    secrets_ = {"admin_token": new_token(), "join_token": new_token()}
    if consent is not None:
        secrets_["consent"] = consent
    _write_store(folder, cfg, secrets_, roster, worlds + checks, practice, tasks)
    write_atomic(folder / "study.yaml", yaml.safe_dump(json.loads(cfg.model_dump_json()), sort_keys=False))
    base = cfg.base_url.rstrip("/")
    csv_path, admin_url = _write_links(folder, base, roster, secrets_["admin_token"])
    join_url = f"{base}/join/{secrets_['join_token']}"
    write_private(folder / "join.txt", join_url + "\n")
    n_tasks = sum(len(ts) for ts in tasks.values())
    return CreatedStudy(folder, csv_path, admin_url, join_url, len(roster.pids), n_tasks, len(worlds))


def _mix_attention(cfg: StudyConfig, roster: _Roster, checks: list[Scenario],
                   tasks: dict[str, list[_TaskRow]]) -> None:
    """Insert each participant's attention-check tasks at seeded positions after the first scored task."""
    for i, pid in enumerate(roster.pids):
        rng = np.random.default_rng([cfg.seed, 17, i])
        head = 1 if cfg.practice else 0
        for j, sc in enumerate(checks):
            agent = (i + j) % sc.k + 1 if cfg.mode == "agent" else None
            at = int(rng.integers(head + 1, len(tasks[pid]) + 1)) if len(tasks[pid]) > head else head
            tasks[pid].insert(at, (sc.name, agent, pid, 2))


def _roster(cfg: StudyConfig, n_worlds: int) -> _Roster:
    """Deal the participants: ids ``P001``..., conditions, fresh tokens, world orders and teams."""
    width = max(3, len(str(cfg.participants)))
    pids = [f"P{i + 1:0{width}d}" for i in range(cfg.participants)]
    conds = _conditions(cfg)
    tokens = [new_token() for _ in pids]
    orders = [_order(cfg, i, n_worlds) for i in range(len(pids))]
    return _Roster(pids, conds, tokens, orders, _teams(cfg, pids, conds))


def _tasks(cfg: StudyConfig, roster: _Roster, worlds: list[Scenario], practice: Scenario | None) -> dict[str, list[_TaskRow]]:
    """Each participant's tasks in their order: the practice world first, then the scored worlds."""
    tasks: dict[str, list[_TaskRow]] = {p: [] for p in roster.pids}
    for pid in roster.pids:
        if practice is not None:
            tasks[pid].append((PRACTICE, 1 if cfg.mode == "agent" else None, pid, 1))
    if cfg.mode == "planner":
        for i, pid in enumerate(roster.pids):
            tasks[pid] += [(worlds[j].name, None, pid, 0) for j in roster.orders[i]]
        return tasks
    plays = _plays(roster.teams, worlds)
    team_of = {m: t for t, ms in roster.teams.items() for m in ms}
    for i, pid in enumerate(roster.pids):
        for j in roster.orders[i]:
            for a in plays.get((pid, worlds[j].name), []):
                tasks[pid].append((worlds[j].name, a, team_of[pid], 0))
    return tasks


def _plays(teams: dict[str, list[str]], worlds: list[Scenario]) -> dict[tuple[str, str], list[int]]:
    """Agent mode: (participant, world) -> the agent numbers that participant plays."""
    plays: dict[tuple[str, str], list[int]] = {}
    for members in teams.values():
        for j, sc in enumerate(worlds):
            for a in range(sc.k):
                # rotate the deal per world, so members play different agent numbers
                who = members[(a + j) % len(members)]
                plays.setdefault((who, sc.name), []).append(a + 1)
    return plays


def _write_images(folder: Path, worlds: list[Scenario]) -> None:
    """``images/WORLD.png``: the paper-style image of each world."""
    from ..render import render_state

    try:
        folder.mkdir(parents=True, exist_ok=True)
        (folder / "images").mkdir(exist_ok=True)
    except OSError as exc:
        raise write_error(exc, folder) from None
    for sc in worlds:
        write_atomic(folder / "images" / f"{sc.name}.png", render_state(sc))


def _write_store(folder: Path, cfg: StudyConfig, meta: dict[str, str], roster: _Roster, worlds: list[Scenario],
                 practice: Scenario | None, tasks: dict[str, list[_TaskRow]]) -> None:
    """``study.sqlite``: the study file, worlds, participants and tasks, in one transaction."""
    store = StudyStore(folder, create=True)
    try:
        with store.transaction() as db:
            db.executemany("INSERT INTO meta VALUES (?, ?)", [
                ("config", cfg.model_dump_json()), *meta.items(),
                ("created", time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())),
            ])
            rows = []
            if practice is not None:
                rows.append((PRACTICE, -1, 1, practice.k, json.dumps(practice.to_dict()), 0))
            rows += [(sc.name, j, 0, sc.k, json.dumps(sc.to_dict()), int(bool(sc.meta.get("attention"))))
                     for j, sc in enumerate(worlds)]
            db.executemany("INSERT INTO worlds (world, position, practice, agents, scenario, attention) "
                           "VALUES (?, ?, ?, ?, ?, ?)", rows)
            db.executemany(
                "INSERT INTO participants (id, token, condition, team, world_order, source, position) "
                "VALUES (?, ?, ?, ?, ?, 'link', ?)",
                [(pid, tok, cond, _team_of(roster.teams, pid), json.dumps([worlds[j].name for j in order]), i)
                 for i, (pid, tok, cond, order)
                 in enumerate(zip(roster.pids, roster.tokens, roster.conds, roster.orders, strict=True))])
            for pid in roster.pids:
                db.executemany(
                    "INSERT INTO tasks (participant, position, world, agent, team, practice, attention) "
                    "VALUES (?, ?, ?, ?, ?, ?, ?)",
                    [(pid, pos, w, a, team, int(kind == 1), int(kind == 2))
                     for pos, (w, a, team, kind) in enumerate(tasks[pid])])
    finally:
        store.close()


def _write_links(folder: Path, base: str, roster: _Roster, admin: str) -> tuple[Path, str]:
    """``participants.csv`` (the links to send out) and ``admin.txt``; returns the CSV's path and the admin URL."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["participant", "condition", "token", "url"])
    for pid, cond, tok in zip(roster.pids, roster.conds, roster.tokens, strict=True):
        w.writerow([pid, cond, tok, f"{base}/p/{tok}"])
    csv_path = write_private(folder / "participants.csv", buf.getvalue())
    admin_url = f"{base}/admin/{admin}"
    write_private(folder / "admin.txt", admin_url + "\n")
    return csv_path, admin_url


def _teams(cfg: StudyConfig, pids: list[str], conds: list[str]) -> dict[str, list[str]]:
    """Team name -> members (agent mode); in planner mode every participant is their own team."""
    if cfg.mode == "planner" or cfg.agents_per_participant == "all":
        return {pid: [pid] for pid in pids}
    teams: dict[str, list[str]] = {}
    for c in cfg.conditions:
        members = [p for p, cond in zip(pids, conds, strict=True) if cond == c.name]
        size = cfg.team_size or max(1, len(members))
        for start in range(0, len(members), size):
            teams[f"{c.name}-T{start // size + 1}"] = members[start:start + size]
    return teams


def _team_of(teams: dict[str, list[str]], pid: str) -> str:
    return next(t for t, ms in teams.items() if pid in ms)
