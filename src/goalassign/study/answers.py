"""What a participant sees for a task, and validation of what they send back.

:func:`task_view` builds the JSON of ``GET /api/{token}/task`` from the same
variables an LLM agent's prompt is made of (:func:`goalassign.llm.prompt.prompt_variables`
at t=0): the agent's position, the other agents, the goals, the obstacles and,
when the condition shows it, the distance table. :func:`parse_answer` checks a
``POST /api/{token}/answer`` body field by field and raises :class:`AnswerError`
(a 400) with a one-line reason. :func:`client_time` takes the page's response time
(``client_ms``) only when it is plausible; :func:`practice_feedback` and
:func:`attention_passed` judge an answer against the world's best one.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..distance import Distances
from ..world import Scenario, goal_label
from .config import Condition
from .store import Task


class AnswerError(ValueError):
    """An invalid answer body; ``str(err)`` is the one-line reason sent back."""


def initial_view(scenario: Scenario, distances: Distances, agent: int) -> Any:
    """The :class:`~goalassign.policies.base.AgentView` of agent ``agent`` (1-based) at t=0."""
    from ..policies.base import AgentView, EpisodeState

    k = scenario.k
    state = EpisodeState(scenario=scenario, distances=distances, t=0,
                         positions=np.asarray(scenario.agents, dtype=np.int64).copy(),
                         active=np.ones(k, dtype=bool), remaining=list(range(k)),
                         targets=np.full(k, -1, dtype=np.int64))
    return AgentView(agent - 1, state)


def task_view(task: Task, scenario: Scenario, distances: Distances, condition: Condition, *, mode: str,
              image_url: str, declared: dict[int, str] | None = None) -> dict[str, Any]:
    """The task JSON a participant's page renders (see the module docstring)."""
    from ..llm.prompt import PromptOptions, prompt_variables

    me = task.agent or 1
    v = prompt_variables(initial_view(scenario, distances, me),
                         PromptOptions(distances=condition.distances, image=True, others="none",
                                       memory=False, ranking="once"))
    agents = [{"number": i + 1, "row": int(r), "col": int(c)} for i, (r, c) in enumerate(scenario.agents.tolist())]
    out: dict[str, Any] = {
        "task": task.id,
        "mode": mode,
        "world": task.world,
        "practice": task.practice,
        "condition": condition.name,
        "letters": v["letters"],
        "agents": [a["number"] for a in agents],
        "image": image_url,
        "size": v["size"],
        "state": {
            "goals": [{"letter": g["letter"], "row": g["row"], "col": g["col"]} for g in v["goals"]],
            "obstacles": [[int(r), int(c)] for r, c in v["obstacles"]],
            "agents": agents,
        },
    }
    if mode == "agent":
        out["agent"] = me
        out["state"]["position"] = {"row": v["row"], "col": v["col"]}
        out["state"]["others"] = [{"number": o["number"], "row": o["row"], "col": o["col"]} for o in v["others"]]
        if condition.others == "declared":
            out["declared"] = {str(a): g for a, g in (declared or {}).items()}
    if condition.distances:
        # every agent's row, as in an LLM agent's prompt under full information
        out["distances"] = {str(r["agent"]): r["distances"] for r in v["distance_rows"]}
    return out


def parse_answer(body: Any, task: Task, scenario: Scenario, *, mode: str) -> dict[str, Any]:
    """The normalised answer to store (``{"assignment": {...}}`` or ``{"ranking": [...]}``)."""
    if not isinstance(body, dict):
        raise AnswerError("the body must be a JSON object")
    letters = [goal_label(g) for g in range(scenario.k)]
    key = "assignment" if mode == "planner" else "ranking"
    other = "ranking" if key == "assignment" else "assignment"
    unknown = sorted(set(body) - {"task", key, "client_ms"})
    if other in body:
        raise AnswerError(f"this study's tasks take '{key}', not '{other}'")
    if unknown:
        raise AnswerError(f"unknown field {unknown[0]!r}")
    if "task" not in body:
        raise AnswerError("missing 'task'")
    if type(body["task"]) is not int:
        raise AnswerError("'task' must be an integer")
    if key not in body:
        raise AnswerError(f"missing '{key}'")
    value = body[key]
    if mode == "planner":
        if not isinstance(value, dict):
            raise AnswerError("'assignment' must be an object {\"1\": \"A\", ...}")
        agents = [str(i + 1) for i in range(scenario.k)]
        extra = [a for a in value if a not in agents]
        if extra:
            raise AnswerError(f"unknown agent {str(extra[0])[:20]!r} (agents are 1..{scenario.k})")
        missing = [a for a in agents if a not in value]
        if missing:
            raise AnswerError(f"missing agent {missing[0]}")
        chosen = [_letter(value[a], letters) for a in agents]
        dup = _duplicate(chosen)
        if dup:
            raise AnswerError(f"goal {dup} is assigned twice")
        return {"assignment": dict(zip(agents, chosen, strict=True))}
    if not isinstance(value, list):
        raise AnswerError("'ranking' must be a list of goal letters")
    ranking = [_letter(x, letters) for x in value]
    dup = _duplicate(ranking)
    if dup:
        raise AnswerError(f"goal {dup} is ranked twice")
    missing_goals = [g for g in letters if g not in ranking]
    if missing_goals:
        raise AnswerError(f"goal {missing_goals[0]} is not ranked (rank all {len(letters)} goals)")
    return {"ranking": ranking}


def _letter(x: Any, letters: list[str]) -> str:
    if not isinstance(x, str) or x.strip().upper() not in letters:
        shown = repr(x)[:20]
        raise AnswerError(f"unknown goal {shown} (goals are {', '.join(letters)})")
    return x.strip().upper()


def _duplicate(xs: list[str]) -> str | None:
    seen: set[str] = set()
    for x in xs:
        if x in seen:
            return x
        seen.add(x)
    return None


#: Largest plausible client response time (24 h), in milliseconds.
MAX_CLIENT_MS = 24 * 3600 * 1000.0


def client_time(body: dict[str, Any]) -> tuple[float | None, str | None]:
    """``(client_ms, flag)``: the page's response time if plausible; otherwise None with
    ``flag`` ``"implausible"`` (negative, over 24 h, not a finite number) or ``"missing"``."""
    if "client_ms" not in body or body["client_ms"] is None:
        return None, "missing"
    v = body["client_ms"]
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or not 0 <= v <= MAX_CLIENT_MS:
        return None, "implausible"
    return float(v), None


def world_numbers(tasks: list[Task], task: Task) -> tuple[int, int]:
    """(number of ``task``'s world, number of worlds) among a participant's non-practice tasks in order."""
    worlds = list(dict.fromkeys(t.world for t in tasks if not t.practice))
    return (worlds.index(task.world) + 1 if task.world in worlds else 0), len(worlds)


def practice_feedback(scenario: Scenario, distances: Distances, answer: dict[str, Any], agent: int | None,
                      max_steps: int = 100) -> dict[str, int | None]:
    """``{"makespan", "best"}`` of a practice answer: a planner assignment scored statically (as the
    study scores it), an agent ranking walked with the other agents choosing their nearest goals."""
    from ..world import goal_index
    from .scoring import score_assignment, walk

    if "assignment" in answer:
        static, simulated, _ = score_assignment(scenario, distances, answer["assignment"], max_steps)
        made = static if static is not None else simulated
    else:
        rankings = {(agent or 1) - 1: [goal_index(x) for x in answer["ranking"]]}
        made = walk(scenario, distances, rankings, max_steps)[2]
    return {"makespan": made, "best": distances.optimal_makespan}


def attention_passed(scenario: Scenario, answer: dict[str, Any], agent: int | None) -> bool:
    """An attention-check answer is right: the world's one best assignment (planner), or the
    agent's own goal ranked first (agent mode)."""
    correct = scenario.meta.get("correct") or {}
    if "assignment" in answer:
        return bool(answer["assignment"] == correct)
    ranking = answer.get("ranking") or []
    return bool(ranking) and ranking[0] == correct.get(str(agent))
