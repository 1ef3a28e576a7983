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
import contextlib
import contextvars
import functools
import hashlib
import re
import string
from collections.abc import Iterator
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources
from pathlib import Path
from typing import Any

from ..distance import UNREACHABLE, Distances
from ..errors import InputError
from ..fileio import read_text
from ..state import AgentView, EpisodeState
from ..vocab import TEMPLATE_NAMES
from ..world import Scenario, goal_label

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
        """The template's text for ``variables``, tidied, rendered within the limits of :func:`render_limited`;
        any failure of the template's own code is one :class:`InputError` naming the template (and the line)."""
        text = render_limited(_compile_named(self.name, self.source), variables, self.name)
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


# ----------------------------------------------------------------------------- the sandbox and its limits

#: Limits of one render, whatever the template (a template file is code of the user's): loop items, calls
#: (macros, methods), calls nested in calls (a macro that calls itself), characters of output and of any
#: string or list the template makes (``*``, ``+``, ``%``, ``~``, a filter, a method: checked before it is
#: made where its size is known from the arguments, else at once after), and the exponent of ``**``.
MAX_LOOP_STEPS = 1_000_000
MAX_CALLS = 100_000
MAX_CALL_DEPTH = 100
MAX_RENDER_CHARS = 16 << 20
MAX_EXPONENT = 1000
#: Tags that would read other files: a template file stands alone.
_REFUSED_TAGS = {"Include": "include", "Import": "import", "FromImport": "from ... import", "Extends": "extends"}
#: Filters whose numeric arguments size their result (a width, a count of pieces).
_SIZING_FILTERS = ("center", "indent", "wordwrap", "truncate", "batch", "slice", "format")
#: The steps and call depth of the render running in this thread (None outside a render).
_BUDGET: contextvars.ContextVar[_Budget | None] = contextvars.ContextVar("goalassign_render_budget", default=None)


def _refuse(problem: str) -> None:
    from jinja2.sandbox import SecurityError

    raise SecurityError(problem)


class _Budget:
    """The loop steps, calls and call depth one render has used (see :data:`MAX_LOOP_STEPS`)."""

    def __init__(self) -> None:
        self.steps = 0
        self.calls = 0
        self.depth = 0

    def step(self) -> None:
        self.steps += 1
        if self.steps > MAX_LOOP_STEPS:
            _refuse(f"more than {MAX_LOOP_STEPS:,} loop steps (a loop too large?)")

    def enter(self) -> None:
        self.calls += 1
        self.depth += 1
        if self.calls > MAX_CALLS:
            _refuse(f"more than {MAX_CALLS:,} calls (a macro that calls itself?)")
        if self.depth > MAX_CALL_DEPTH:
            _refuse(f"calls nested more than {MAX_CALL_DEPTH} deep (a macro that calls itself?)")


def _sized(value: Any) -> Any:
    """``value``, refused when it is a string or a sequence over :data:`MAX_RENDER_CHARS`."""
    if isinstance(value, str | list | tuple | dict) and len(value) > MAX_RENDER_CHARS:
        _refuse(f"a {type(value).__name__} of {len(value):,} items, over the {MAX_RENDER_CHARS:,} limit")
    return value


def _small_numbers(values: Any) -> None:
    """Refuse a whole number above :data:`MAX_RENDER_CHARS` among ``values`` (a width or a count)."""
    for v in values:
        if isinstance(v, int) and abs(v) > MAX_RENDER_CHARS:
            _refuse(f"the number {_short(v)} as a width or a count, over the {MAX_RENDER_CHARS:,} limit")


def _small_widths(text: str) -> None:
    """Refuse a format string (``%`` or ``str.format``) whose widths or precisions are over the limit."""
    _small_numbers(int(n) for n in re.findall(r"%[-#0 +]*(\d+)", text))
    with contextlib.suppress(ValueError):
        for _, _, spec, _ in string.Formatter().parse(text):
            _small_numbers(int(n) for n in re.findall(r"\d+", spec or ""))


def _check_binop(operator: str, left: Any, right: Any) -> None:
    """Refuse a ``*``, ``+``, ``%`` or ``**`` whose result would be too large, before it is made."""
    seq_types = (str, list, tuple)
    if operator == "**" and isinstance(left, int | float) and isinstance(right, int | float) \
            and abs(right) > MAX_EXPONENT and abs(left) > 1:
        _refuse(f"an exponent above {MAX_EXPONENT} ({_short(right)})")
    if operator == "*":
        seq, times = (left, right) if isinstance(left, seq_types) else (right, left)
        if isinstance(seq, seq_types) and isinstance(times, int) and len(seq) * times > MAX_RENDER_CHARS:
            _refuse(f"a repetition of {len(seq):,} x {_short(times)} items, over the {MAX_RENDER_CHARS:,} limit")
    if operator == "+" and isinstance(left, seq_types) and isinstance(right, seq_types) \
            and len(left) + len(right) > MAX_RENDER_CHARS:
        _refuse(f"a concatenation over the {MAX_RENDER_CHARS:,} limit")
    if operator == "%" and isinstance(left, str):
        _small_widths(left)
        _small_numbers(right if isinstance(right, tuple) else (right,))


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def _guarded_filter(fn: Any, sizing: bool) -> Any:
    """Filter ``fn`` with its result checked (:func:`_sized`), and, when it is ``sizing``, its numbers and
    format widths before it runs."""
    @functools.wraps(fn)  # keeps Jinja's pass_context/pass_environment marks
    def guarded(*args: Any, **kwargs: Any) -> Any:
        if sizing:
            _small_numbers([*args[1:], *kwargs.values()])
            if fn.__name__ == "do_format" and args and isinstance(args[0], str):
                _small_widths(args[0])
        return _sized(fn(*args, **kwargs))

    return guarded


@lru_cache(maxsize=1)
def _environment() -> Any:
    """The one Jinja environment of every template: sandboxed, strict undefined variables, no loader (no
    include/import/extends), ``trim_blocks``/``lstrip_blocks``; every call, loop item, ``*``, ``+``, ``%``,
    ``**``, ``~`` and sizing filter counted or checked against the limits above."""
    import jinja2
    from jinja2.sandbox import SandboxedEnvironment

    class LimitedEnvironment(SandboxedEnvironment):
        intercepted_binops = frozenset({"*", "+", "%", "**"})

        def call_binop(self, context: Any, operator: str, left: Any, right: Any) -> Any:
            _check_binop(operator, left, right)
            return _sized(super().call_binop(context, operator, left, right))

        def call(__self, __context: Any, __obj: Any, *args: Any, **kwargs: Any) -> Any:  # noqa: N805
            budget = _BUDGET.get()
            if budget is None:
                return super().call(__context, __obj, *args, **kwargs)
            _small_numbers([*args, *kwargs.values()])
            budget.enter()
            try:
                return _sized(super().call(__context, __obj, *args, **kwargs))
            finally:
                budget.depth -= 1

        def wrap_str_format(self, value: Any) -> Any:
            owner = getattr(value, "__self__", None)
            if isinstance(owner, str) and getattr(value, "__name__", "") in ("format", "format_map"):
                _small_widths(owner)  # every str.format and format_map a template reaches comes here
            return super().wrap_str_format(value)

        def limited_text(self, value: Any) -> Any:
            """``value`` (a ``~`` concatenation), refused over the size limit (every ``~`` goes through here)."""
            return _sized(value)

        def limited_iter(self, iterable: Any) -> Iterator[Any]:
            """``iterable``'s items, each a step of the render's budget (every ``{% for %}`` goes through here)."""
            budget = _BUDGET.get()
            for item in iterable:
                if budget is not None:
                    budget.step()
                yield item

    env = LimitedEnvironment(trim_blocks=True, lstrip_blocks=True, keep_trailing_newline=True,
                             undefined=jinja2.StrictUndefined, autoescape=False)
    for name, fn in list(env.filters.items()):  # every filter's result is checked, the sizing ones' numbers too
        env.filters[name] = _guarded_filter(fn, name in _SIZING_FILTERS)
    return env


@lru_cache(maxsize=32)
def _compile(source: str) -> Any:
    """``source`` compiled in :func:`_environment`, every ``{% for %}`` counted; :class:`InputError` for a
    syntax error or a tag that reads other files."""
    import jinja2
    from jinja2 import nodes

    env = _environment()
    try:
        tree = env.parse(source)
    except jinja2.TemplateSyntaxError as exc:
        raise InputError(f"template syntax error at line {exc.lineno}: {exc.message}") from None
    for node in tree.find_all(tuple(getattr(nodes, n) for n in _REFUSED_TAGS)):
        tag = _REFUSED_TAGS[type(node).__name__]
        raise InputError(f"line {node.lineno}: {{% {tag} %}} is not allowed: a template stands alone "
                         "(no other file is read)")
    for loop in tree.find_all(nodes.For):
        loop.iter = nodes.Call(nodes.EnvironmentAttribute("limited_iter"), [loop.iter], [], None, None,
                               lineno=loop.lineno)
    for parent in list(tree.find_all(nodes.Node)):  # every ~ result checked at once (a doubling in a loop)
        for field in parent.fields:
            child = getattr(parent, field, None)
            if isinstance(child, nodes.Concat):
                setattr(parent, field, _text_check(child))
            elif isinstance(child, list):
                setattr(parent, field, [_text_check(c) if isinstance(c, nodes.Concat) else c for c in child])
    return env.from_string(tree)


def _text_check(node: Any) -> Any:
    """``node`` (a ``~``) wrapped in the environment's ``limited_text``."""
    from jinja2 import nodes

    return nodes.Call(nodes.EnvironmentAttribute("limited_text"), [node], [], None, None, lineno=node.lineno)


def _compile_named(name: str, source: str) -> Any:
    """:func:`_compile`, its errors naming the template."""
    try:
        return _compile(source)
    except InputError as exc:
        raise InputError(exc.problem, name) from None


def render_limited(template: Any, variables: dict[str, Any], name: str) -> str:
    """``template`` (from :func:`_compile`) rendered with ``variables`` within the limits
    (:data:`MAX_LOOP_STEPS`, :data:`MAX_CALLS`, :data:`MAX_CALL_DEPTH`, :data:`MAX_RENDER_CHARS`). Any exception of the template's code (an undefined
    variable, a division by zero, a limit) is an :class:`InputError` naming ``name`` and the line."""
    token = _BUDGET.set(_Budget())
    pieces: list[str] = []
    size = 0
    try:
        for piece in template.generate(**variables):
            size += len(piece)
            if size > MAX_RENDER_CHARS:
                _refuse(f"more than {MAX_RENDER_CHARS:,} characters of output")
            pieces.append(piece)
    except Exception as exc:  # the template's own code: whatever it raises is the template's error
        where = _template_line(exc)
        raise InputError(f"cannot render the template{where}: {type(exc).__name__}: {exc}", name) from None
    finally:
        _BUDGET.reset(token)
    return "".join(pieces)


def _template_line(exc: BaseException) -> str:
    """`` at line N``: the template line ``exc`` was raised at (Jinja maps its frames to template lines)."""
    line = None
    tb = exc.__traceback__
    while tb is not None:
        if tb.tb_frame.f_code.co_filename == "<template>":
            line = tb.tb_lineno
        tb = tb.tb_next
    return f" at line {line}" if line is not None else ""


def load_template(spec: str | None) -> PromptTemplate:
    """A builtin template by name (None: ``paper``; an empty name is refused) or a template file by path.

    A file is compiled (a syntax error, ``{% include %}``, ``{% import %}`` or ``{% extends %}`` is refused)
    and rendered once on a small sample world (:func:`sample_view`), so an undefined variable, a division by
    zero or a limit stops here, in one line naming the file, before any episode; one that fails only on
    some other world stops at that world's first prompt, in the same line.
    """
    name = "paper" if spec is None else spec
    if name in BUILTIN_TEMPLATES:
        text = resources.files("goalassign.llm").joinpath("templates", f"{name}.j2").read_text("utf-8")
        return PromptTemplate(name, text)
    if not name.strip():
        raise InputError("the template is empty: give " + " or ".join(BUILTIN_TEMPLATES) + " or a template file")
    p = Path(name)
    if not p.is_file():
        raise InputError(
            f"no such template {name!r}: give {' or '.join(BUILTIN_TEMPLATES)} or a template file"
        )
    template = PromptTemplate(str(p), read_text(p))
    _trial_render(template.name, template.source)
    return template


@lru_cache(maxsize=32)
def _trial_render(name: str, source: str) -> None:
    """Render ``source`` once on :func:`sample_view` (its errors are those of :meth:`PromptTemplate.render`)."""
    PromptTemplate(name, source).render(prompt_variables(sample_view(), PromptOptions()))


def sample_view() -> AgentView:
    """Agent 1's view of a small world after one step, every variable with a value: a 6x6 grid, 3 agents,
    3 goals, 2 obstacles (the trial render of a template file)."""
    import numpy as np

    sc = Scenario.from_cells(6, agents=[[0, 0], [2, 3], [5, 5]], goals=[[1, 4], [0, 5], [4, 1]],
                             obstacles=[[2, 2], [3, 3]], name="sample")
    state = EpisodeState(scenario=sc, distances=Distances(sc), t=1, positions=np.array([[0, 1], [2, 4], [5, 4]]),
                         active=np.ones(3, bool), remaining=[0, 1, 2], targets=np.array([1, 0, 2]),
                         moves=[["right"], ["right"], ["left"]], choices=[[1], [0], [2]],
                         trail=[[(0, 0), (0, 1)], [(2, 3), (2, 4)], [(5, 5), (5, 4)]],
                         answers=[[(0, 1, "B is mine")], [(0, 0, None)], [(0, 2, None)]])
    return AgentView(0, state)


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
