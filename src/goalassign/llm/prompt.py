"""Prompts of LLM agents: the variables of one agent's view, rendered by a template.

Templates are Jinja2 files (``templates/paper.j2``: the paper's prompt;
``templates/informed.j2``: ours, the paper's plus the rules it never stated;
``templates/compact.j2``: short, for small models; or a file of your own passed
as ``--template PATH``), rendered in a sandbox with
``trim_blocks``/``lstrip_blocks`` and strict undefined variables (a typo in a
template is an error, not an empty string). Variants are options, not copies:
every template sees the same variables and decides what to show with ``{% if %}``.

Variables (coordinates are ``(row, col)``, row 0 at the bottom, col 0 at the left):

=================  ==========================================================
``agent``          this agent's number (1-based; lower numbers have priority)
``size``           grid side N
``n_agents``       agents still on the board (including this one)
``n_goals``        unclaimed goals
``n_agents_total`` agents of the world; ``n_goals_total`` goals of the world
``t``              timestep (0 at the start)
``round``          1, or 2 in the second round of the two-round protocol
``ranking_mode``   ``"once"`` (rank at t=0 only) or ``"every-step"``
``position``       this agent's cell, formatted ``"(r, c)"``; also ``row``, ``col``
``cell``           this agent's cell index ``r*N + c + 1`` (as in the image)
``letters``        unclaimed goal letters, list; ``letters_text`` ``"A, B, C"``
``goals``          unclaimed goals: dicts ``letter, row, col, pos, cell``
``goals_text``     ``"A at (1, 4); B at (0, 6)"``
``claimed_text``   letters of goals already claimed, or ``""``
``others``         other active agents: dicts ``number, row, col, pos, cell``
``others_text``    ``"agent 2 at (3, 5); ..."`` or ``"none"``
``agents_text``    every active agent, this one included: ``"1 at (3, 1); 2 at (3, 5)"``
``obstacles``      obstacle cells (the world's own), list of ``(r, c)``;
                   with ``reference_defects`` the reference code's fixed list
                   (2, 2), (3, 3), (4, 1) instead, in every obstacle variable
``obstacles_text`` ``"(3, 3), (4, 4)"`` or ``"none"``
``obstacle_rows_text``
                   the same grouped by row: ``"3: 3, 7; 4: 4"`` (row: cols)
``n_obstacles``    number of obstacle cells
``show_distances`` the distance-table variant is on
``distance_table`` text table: agents (rows) x unclaimed goals, BFS steps
                   from current cells around obstacles, ``-`` = unreachable
``distance_rows``  the same as dicts ``agent, is_self, distances`` (letter -> int, None if unreachable)
``team_distance_table``
                   ``distance_table`` without the ``(you)`` mark: the same text for
                   every agent of a step (a shared prompt prefix)
``full_distance_table``
                   every agent (rows; finished ones ``∞``) x every goal (claimed
                   ones marked ``*``), as the paper's prompt shows it
``others_mode``    ``"none"``, ``"previous"`` or ``"provisional"``
``declared``       other agents' declared targets (dicts ``agent, goal``) or ``[]``
``declared_text``  ``"agent 2 -> B; agent 3 -> none"`` or ``""``
``declared_kind``  what ``declared`` is: ``"targets from the previous step"``,
                   ``"provisional first-round choices"``, or ``""``
``memory``         the memory variant is on
``last_moves``     this agent's last 5 moves (``up``/``down``/``left``/``right``/``stay``)
``last_choices``   this agent's last 5 assigned targets (letters; ``none`` if none)
``moves_text``     ``last_moves`` joined by ``", "`` (``"none yet"`` if empty)
``choices_text``   ``last_choices`` joined the same way
``trail``          this agent's last 5 moves as ``"(r, c) -> (r, c)"``; ``trail_text``
``selections``     its last 5 answers: dicts ``step, goal, explanation`` (first
                   choice and its own explanation); ``selections_text``
                   ``"step 0: goal B (B is closest to me); ..."``
``reference_defects``
                   the reference code's prompt defects are reproduced (see docs/semantics.md)
``image``          the labeled grid image is attached
``answer_format``  the JSON object to answer with, as text
``restricted``     restricted information: only this agent's own data is shown
=================  ==========================================================
"""

from __future__ import annotations

import base64
import hashlib
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources
from pathlib import Path
from typing import Any

from ..distance import UNREACHABLE
from ..errors import InputError
from ..fileio import read_text
from ..state import AgentView
from ..vocab import TEMPLATE_NAMES
from ..world import goal_label

#: Templates shipped with the package (``--template NAME``).
BUILTIN_TEMPLATES: tuple[str, ...] = TEMPLATE_NAMES
#: The obstacle list the reference code wrote into every prompt, whatever the world (a defect).
REFERENCE_OBSTACLES: tuple[tuple[int, int], ...] = ((2, 2), (3, 3), (4, 1))
INFINITY = "\u221e"
#: How many past moves / choices the memory variant shows.
MEMORY = 5

ANSWER_FORMAT = '{"reasoning": "...", "explanation": "...", "ranking": ["A", "B", ...]}'


@dataclass(frozen=True)
class PromptOptions:
    """The prompt variants (see the CLI's --distances, --image, --others, --memory, --ranking)."""

    distances: bool = True
    image: bool = False
    others: str = "previous"
    memory: bool = True
    ranking: str = "every-step"
    reference_defects: bool = False


@dataclass(frozen=True)
class PromptTemplate:
    """A loaded template: its name (builtin name or file path), source and content hash."""

    name: str
    source: str

    @property
    def sha(self) -> str:
        return hashlib.sha256(self.source.encode("utf-8")).hexdigest()[:16]

    def render(self, variables: dict[str, Any]) -> str:
        import jinja2

        try:
            text = _compile(self.source).render(**variables)
        except jinja2.TemplateError as exc:
            raise InputError(f"template {self.name}: {exc}") from None
        # Tidy: no trailing spaces, at most one blank line in a row, one final newline.
        lines = [ln.rstrip() for ln in text.splitlines()]
        out: list[str] = []
        for ln in lines:
            if ln == "" and (not out or out[-1] == ""):
                continue
            out.append(ln)
        while out and out[-1] == "":
            out.pop()
        return "\n".join(out) + "\n"


@lru_cache(maxsize=32)
def _compile(source: str) -> Any:
    import jinja2
    from jinja2.sandbox import SandboxedEnvironment

    env = SandboxedEnvironment(
        trim_blocks=True,
        lstrip_blocks=True,
        keep_trailing_newline=True,
        undefined=jinja2.StrictUndefined,
        autoescape=False,
    )
    try:
        return env.from_string(source)
    except jinja2.TemplateSyntaxError as exc:
        raise InputError(f"template syntax error at line {exc.lineno}: {exc.message}") from None


def load_template(spec: str | None) -> PromptTemplate:
    """A builtin template by name (default ``paper``) or a template file by path."""
    name = spec or "paper"
    if name in BUILTIN_TEMPLATES:
        text = resources.files("goalassign.llm").joinpath("templates", f"{name}.j2").read_text("utf-8")
        return PromptTemplate(name, text)
    p = Path(name)
    if not p.is_file():
        raise InputError(
            f"no such template {name!r}: give {' or '.join(BUILTIN_TEMPLATES)} or a template file"
        )
    text = read_text(p)
    _compile(text)  # syntax errors surface now, not at the first call
    return PromptTemplate(str(p), text)


def _pos(r: int, c: int) -> str:
    return f"({r}, {c})"


def _cell(r: int, c: int, n: int) -> str:
    return f"{r * n + c + 1:0{len(str(n * n))}d}"


def prompt_variables(view: AgentView, opts: PromptOptions) -> dict[str, Any]:
    """Every template variable of one agent's prompt (see the module docstring).

    One group of variables per helper, merged in the order the module docstring lists them.
    """
    letters = [goal_label(g) for g in view.state.remaining]
    return {
        **_self_variables(view, opts),
        **_goal_variables(view),
        **_agent_variables(view),
        **_obstacle_variables(view, opts),
        **_distance_variables(view, opts, letters),
        **_declared_variables(view, opts),
        **_memory_variables(view, opts),
        "reference_defects": bool(opts.reference_defects),
        "image": bool(opts.image),
        "answer_format": ANSWER_FORMAT,
        "restricted": _restricted(view),
    }


def _restricted(view: AgentView) -> bool:
    """Restricted information: the prompt shows only the agent's own data."""
    return view.information != "full"


def _self_variables(view: AgentView, opts: PromptOptions) -> dict[str, Any]:
    """Who and where the agent is, the board's counts and the clock."""
    st = view.state
    sc = st.scenario
    r0, c0 = view.position
    return {
        "agent": view.index + 1,
        "size": sc.size,
        "n_agents": len(st.active_agents),
        "n_goals": len(st.remaining),
        "n_agents_total": sc.k,
        "n_goals_total": len(sc.goals),
        "t": int(st.t),
        "round": 2 if st.provisional is not None else 1,
        "ranking_mode": opts.ranking,
        "position": _pos(r0, c0),
        "row": r0,
        "col": c0,
        "cell": _cell(r0, c0, sc.size),
    }


def _goal_variables(view: AgentView) -> dict[str, Any]:
    """The unclaimed goals (letters, cells) and the letters of the claimed ones."""
    st = view.state
    sc = st.scenario
    remaining = list(st.remaining)
    letters = [goal_label(g) for g in remaining]
    goals = []
    for g in remaining:
        r, c = int(sc.goals[g][0]), int(sc.goals[g][1])
        goals.append({"letter": goal_label(g), "row": r, "col": c, "pos": _pos(r, c), "cell": _cell(r, c, sc.size)})
    unclaimed = set(remaining)
    claimed = [goal_label(g) for g in range(len(sc.goals)) if g not in unclaimed]  # more than k in a dynamic world
    return {
        "letters": letters,
        "letters_text": ", ".join(letters),
        "goals": goals,
        "goals_text": "; ".join(f"{g['letter']} at {g['pos']}" for g in goals),
        "claimed_text": ", ".join(claimed),
    }


def _agent_variables(view: AgentView) -> dict[str, Any]:
    """The other active agents (hidden under restricted information) and every active agent's cell."""
    st = view.state
    n = st.scenario.size
    restricted = _restricted(view)
    others = []
    for i in st.active_agents:
        if i == view.index:
            continue
        r, c = int(st.positions[i][0]), int(st.positions[i][1])
        others.append({"number": i + 1, "row": r, "col": c, "pos": _pos(r, c), "cell": _cell(r, c, n)})
    return {
        "others": [] if restricted else others,
        "agents_text": "; ".join(
            f"{i + 1} at {_pos(int(st.positions[i][0]), int(st.positions[i][1]))}" for i in st.active_agents),
        "others_text": "none" if restricted or not others else "; ".join(f"agent {o['number']} at {o['pos']}" for o in others),
    }


def _obstacle_variables(view: AgentView, opts: PromptOptions) -> dict[str, Any]:
    """The world's obstacle cells (the reference code's fixed list with ``reference_defects``)."""
    obstacles = list(REFERENCE_OBSTACLES) if opts.reference_defects else view.state.scenario.obstacle_cells
    return {
        "obstacles": obstacles,
        "obstacles_text": ", ".join(_pos(r, c) for r, c in obstacles) or "none",
        "obstacle_rows_text": _by_row(obstacles),
        "n_obstacles": len(obstacles),
    }


def _distance_variables(view: AgentView, opts: PromptOptions, letters: list[str]) -> dict[str, Any]:
    """The distance tables: current cells, around obstacles, other agents ignored."""
    st = view.state
    me = view.index
    restricted = _restricted(view)
    remaining = list(st.remaining)
    distance_rows = []
    for i in ([me] if restricted else st.active_agents):
        r, c = int(st.positions[i][0]), int(st.positions[i][1])
        d: Any = st.distances.fields[remaining, r, c] if remaining else []
        distance_rows.append({
            "agent": i + 1,
            "is_self": i == me,
            "distances": {lab: (None if int(v) == UNREACHABLE else int(v)) for lab, v in zip(letters, d, strict=True)},
        })
    table = _distance_table(distance_rows, letters)
    return {
        "show_distances": bool(opts.distances),
        "distance_table": table,
        "distance_rows": distance_rows,
        "full_distance_table": _full_table(st, me, restricted),
        "team_distance_table": _distance_table(
            [{**row, "is_self": False} for row in distance_rows], letters) if not restricted else table,
    }


def _declared_variables(view: AgentView, opts: PromptOptions) -> dict[str, Any]:
    """The other agents' declared targets: the previous step's, or the two-round protocol's provisional ones."""
    st = view.state
    declared: list[dict[str, Any]] = []
    declared_kind = ""
    source = None
    if opts.others == "previous" and st.t > 0:
        source, declared_kind = st.targets, "targets from the previous step"
    elif opts.others == "provisional" and st.provisional is not None:
        source, declared_kind = st.provisional, "provisional first-round choices"
    if source is not None:
        for i in st.active_agents:
            if i == view.index:
                continue
            g = int(source[i])
            declared.append({"agent": i + 1, "goal": goal_label(g) if g >= 0 else None})
    return {
        "others_mode": opts.others,
        "declared": declared,
        "declared_text": "; ".join(f"agent {d['agent']} -> {d['goal'] or 'none'}" for d in declared),
        "declared_kind": declared_kind,
    }


def _memory_variables(view: AgentView, opts: PromptOptions) -> dict[str, Any]:
    """The memory variant: this agent's last :data:`MEMORY` moves, cells, answers and assigned targets."""
    st = view.state
    me = view.index
    moves = list(st.moves[me][-MEMORY:]) if st.moves and opts.memory else []
    cells = st.trail[me][-(MEMORY + 1):] if st.trail and opts.memory else []
    trail = [f"{_pos(*a)} -> {_pos(*b)}" for a, b in zip(cells, cells[1:], strict=False)]
    selections = [{"step": t_, "goal": goal_label(g) if g >= 0 else "none", "explanation": e}
                  for t_, g, e in (st.answers[me][-MEMORY:] if st.answers and opts.memory else [])]
    choices = [goal_label(g) if g >= 0 else "none" for g in (st.choices[me][-MEMORY:] if st.choices and opts.memory else [])]
    return {
        "memory": bool(opts.memory),
        "last_moves": moves,
        "last_choices": choices,
        "moves_text": ", ".join(moves) or "none yet",
        "choices_text": ", ".join(choices) or "none yet",
        "trail": trail,
        "trail_text": ", ".join(trail) or "none yet",
        "selections": selections,
        "selections_text": "; ".join(
            f"step {x['step']}: goal {x['goal']}" + (f" ({_one_line(x['explanation'])})" if x["explanation"] else "")
            for x in selections) or "none yet",
    }


def _one_line(text: Any, limit: int = 300) -> str:
    t = " ".join(str(text).split())
    return t if len(t) <= limit else t[: limit - 3] + "..."


def _full_table(st: Any, me: int, restricted: bool) -> str:
    """Every agent (finished ones all ``∞``) x every goal (claimed ones marked ``*``)."""
    sc = st.scenario
    unclaimed = set(st.remaining)
    n_goals = len(sc.goals)  # the goals so far: more than the agents in a dynamic world
    head = ["agent", *(goal_label(g) + ("" if g in unclaimed else "*") for g in range(n_goals))]
    body = []
    for i in ([me] if restricted else range(sc.k)):
        label = f"{i + 1} (you)" if i == me else str(i + 1)
        if not st.active[i]:
            body.append([label] + [INFINITY] * n_goals)
            continue
        r, c = int(st.positions[i][0]), int(st.positions[i][1])
        d = st.distances.fields[:, r, c].tolist()
        body.append([label] + ["-" if v == UNREACHABLE else str(v) for v in d])
    return _format_table(head, body)


def _by_row(cells: list[tuple[int, int]]) -> str:
    rows: dict[int, list[int]] = {}
    for r, c in cells:
        rows.setdefault(r, []).append(c)
    return "; ".join(f"{r}: {', '.join(map(str, sorted(cs)))}" for r, cs in sorted(rows.items())) or "none"


def _distance_table(rows: list[dict[str, Any]], letters: list[str]) -> str:
    if not letters:
        return ""
    head = ["agent", *letters]
    body = []
    for row in rows:
        label = f"{row['agent']} (you)" if row["is_self"] else str(row["agent"])
        body.append([label] + ["-" if row["distances"][lab] is None else str(row["distances"][lab]) for lab in letters])
    return _format_table(head, body)


def _format_table(head: list[str], body: list[list[str]]) -> str:
    widths = [max(len(r[i]) for r in [head, *body]) for i in range(len(head))]
    fmt = lambda r: " | ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths, strict=True)))  # noqa: E731
    return "\n".join([fmt(head), "-+-".join("-" * w for w in widths), *(fmt(r) for r in body)])


def build_prompt(view: AgentView, template: PromptTemplate, opts: PromptOptions) -> str:
    """The text of one agent's prompt."""
    return template.render(prompt_variables(view, opts))


def user_message(text: str, image: tuple[bytes, str] | None) -> tuple[list[dict[str, Any]], Any]:
    """The one user message of a call (text, then the PNG as a data URL) and its recorded form
    (the image by its sha256 and path under the records folder instead of its bytes)."""
    if image is None:
        return [{"role": "user", "content": text}], text
    url = "data:image/png;base64," + base64.b64encode(image[0]).decode("ascii")
    content = [{"type": "text", "text": text}, {"type": "image_url", "image_url": {"url": url}}]
    shown = [{"type": "text", "text": text}, {"type": "image", "sha256": image[1], "path": f"images/{image[1]}.png"}]
    return [{"role": "user", "content": content}], shown


def answer_schema(letters: list[str], *, max_chars: int | None = None, exact_items: bool = False) -> dict[str, Any]:
    """JSON schema of the answer ``{"reasoning", "explanation", "ranking"}``.

    ``ranking`` items are restricted to the unclaimed ``letters``. For grammar-
    constrained local models, ``max_chars`` bounds the two free-text fields so a
    complete object always fits in the token budget, and ``exact_items`` asks
    for exactly one entry per goal.
    """
    reasoning: dict[str, Any] = {"type": "string"}
    explanation: dict[str, Any] = {"type": "string"}
    if max_chars is not None:
        reasoning["maxLength"] = max(8, max_chars * 3 // 4)
        explanation["maxLength"] = max(8, max_chars // 4)
    ranking: dict[str, Any] = {"type": "array", "items": {"type": "string", "enum": list(letters)}}
    if exact_items:
        ranking["minItems"] = len(letters)
        ranking["maxItems"] = len(letters)
    return {
        "type": "object",
        "properties": {"reasoning": reasoning, "explanation": explanation, "ranking": ranking},
        "required": ["reasoning", "explanation", "ranking"],
        "additionalProperties": False,
    }
