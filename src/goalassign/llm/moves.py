"""Navigation ``llm``: one agent's move call, its prompt, its answer and its decoding.

The execution side (:mod:`goalassign.execution.navigation`) builds one typed
:class:`~goalassign.state.MoveQuery` per agent and step (its cell, target,
distance, window and the four neighbours with their legality);
:meth:`goalassign.policies.llm.LLMPolicy.choose_moves` asks here:
:func:`move_variables` renders ``templates/move.j2`` from the query, the call
goes through the policy's :class:`~goalassign.llm.session.ModelSession`
(``"kind": "move"``) and :func:`parse_move` reads the answer. The call decodes
with the strategy's temperature and seed, a cap of :data:`MOVE_MAX_TOKENS`
tokens and structured output (a JSON schema whose ``move`` is an enum of the
five words: ``json_schema`` on api.openai.com, ``json_object`` with the schema
elsewhere and on a local backend; a strategy's own ``structured`` wins, and
``none`` is free text). A dry run answers the BFS rule's move
(:func:`goalassign.state.bfs_move`).
"""

from __future__ import annotations

import json
import re
from dataclasses import asdict, dataclass
from functools import lru_cache
from importlib import resources
from typing import TYPE_CHECKING, Any

from ..state import MoveQuery, Neighbour, bfs_move
from ..world import MOVE_NAMES, goal_label
from .backends import Request, default_structured
from .decoding import resolve_decoding
from .prompt import PromptTemplate

if TYPE_CHECKING:
    from ..spec import StrategySpec
    from .callrecord import ModelCall
    from .session import ModelSession

__all__ = ["ANSWER_FORMAT", "MOVE_MAX_TOKENS", "MOVE_WORDS", "MoveDecoding", "ask_move", "move_schema",
           "move_template", "move_variables", "parse_move", "resolve_move_decoding"]

#: The five answers, in the reference rule's tie order (up, down, left, right), then stay.
MOVE_WORDS: tuple[str, ...] = (*MOVE_NAMES, "stay")
#: Token cap of a move answer ({"move": "right"} and some slack for whitespace).
MOVE_MAX_TOKENS = 32
ANSWER_FORMAT = '{"move": "up"}'


@dataclass(frozen=True)
class MoveDecoding:
    """How a move call decodes (part of a strategy's fingerprint)."""

    temperature: float | None
    structured: str
    max_tokens: int

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def resolve_move_decoding(spec: StrategySpec, *, local: bool) -> MoveDecoding:
    """The strategy's temperature, structured output (its own ``structured``, else ``json_object`` on a
    local backend and the endpoint's default on a remote one) and :data:`MOVE_MAX_TOKENS`."""
    temperature = resolve_decoding(spec, local=local).temperature
    structured = spec.structured or ("json_object" if local else default_structured(spec.base_url))
    return MoveDecoding(temperature, structured, MOVE_MAX_TOKENS)


def move_schema() -> dict[str, Any]:
    """JSON schema of a move answer: ``{"move": one of MOVE_WORDS}``."""
    return {"type": "object", "properties": {"move": {"type": "string", "enum": list(MOVE_WORDS)}},
            "required": ["move"], "additionalProperties": False}


@lru_cache(maxsize=1)
def move_template() -> PromptTemplate:
    """The move prompt, ``llm/templates/move.j2``."""
    text = resources.files("goalassign.llm").joinpath("templates", "move.j2").read_text("utf-8")
    return PromptTemplate("move", text)


_WORD = re.compile(r"^\W*(up|down|left|right|stay)\W*$", re.IGNORECASE)


def parse_move(text: str) -> str | None:
    """The move of an answer: ``move`` of the first JSON object that has one, else an answer that is
    only one of the five words (quotes and punctuation around it allowed). None: unparsable."""
    decoder = json.JSONDecoder()
    for m in re.finditer(r"\{", text):
        try:
            obj, _ = decoder.raw_decode(text, m.start())
        except ValueError:
            continue
        if isinstance(obj, dict) and "move" in obj:
            v = obj["move"]
            word = v.strip().lower() if isinstance(v, str) else ""
            return word if word in MOVE_WORDS else None
    w = _WORD.match(text)
    return w.group(1).lower() if w else None


# ----------------------------------------------------------------------------- the prompt


def _pos(cell: tuple[int, int]) -> str:
    return f"({cell[0]}, {cell[1]})"


def _steps(d: int | None) -> str:
    return "unreachable" if d is None else f"{d} step" + ("" if d == 1 else "s")


def window_text(q: MoveQuery) -> str:
    """The query's window as the prompt shows it: a ``col`` header line, then one ``row`` line per row
    (the highest first), numbers outside the grid shown as ``-``."""
    half = len(q.window) // 2
    r0, c0 = q.cell
    cols = range(c0 - half, c0 + half + 1)
    rows = range(r0 + half, r0 - half - 1, -1)
    width = max(2, *(len(x) for line in q.window for x in line), *(len(str(c)) for c in cols))

    def label(v: int) -> str:
        return str(v) if 0 <= v < q.size else "-"

    lead = max(len(label(r)) for r in rows)
    text = ["col " + " " * lead + " " + " ".join(label(c).rjust(width) for c in cols)]
    for r, line in zip(rows, q.window, strict=True):
        text.append(f"row {label(r).rjust(lead)} " + " ".join(x.rjust(width) for x in line))
    return "\n".join(text)


def _neighbour_line(nb: Neighbour, toward: str) -> str:
    if nb.legal:
        return f"{nb.move}: {_pos(nb.cell)}, free, {_steps(nb.distance)} from there to {toward}"
    if nb.blocked == "off the grid":
        return f"{nb.move}: off the grid (illegal)"
    what = "an obstacle" if nb.blocked == "obstacle" else nb.blocked
    return f"{nb.move}: {_pos(nb.cell)}, blocked by {what} (illegal)"


def move_variables(q: MoveQuery, memory: bool = True) -> dict[str, Any]:
    """The variables of one agent's move prompt (see ``templates/move.j2``)."""
    target = goal_label(q.target) if q.target >= 0 else None
    toward = f"goal {target}" if target is not None else "the nearest cell you have not seen"
    nb_lines = [_neighbour_line(nb, toward) for nb in q.neighbours]
    nb_lines.append(f"stay: {_pos(q.cell)}, {_steps(q.distance)} to {toward}")
    moves = list(q.recent) if memory else []
    return {
        "agent": q.agent + 1,
        "t": q.t,
        "size": q.size,
        "position": _pos(q.cell),
        "target": target,
        "target_pos": _pos(q.target_cell) if q.target_cell is not None else None,
        "view_radius": q.view_radius,
        "distance": q.distance,
        "distance_text": _steps(q.distance),
        "window": len(q.window),
        "window_text": window_text(q),
        "neighbours": [{"move": nb.move, "pos": _pos(nb.cell), "legal": nb.legal, "blocked": nb.blocked,
                        "distance": nb.distance} for nb in q.neighbours],
        "neighbours_text": "\n".join(nb_lines),
        "legal_text": ", ".join([nb.move for nb in q.neighbours if nb.legal] + ["stay"]),
        "memory": bool(memory),
        "moves_text": ", ".join(moves) or "none yet",
        "answer_format": ANSWER_FORMAT,
        "move_words": list(MOVE_WORDS),
    }


# ----------------------------------------------------------------------------- the call


def ask_move(session: ModelSession, q: MoveQuery, dec: MoveDecoding, *,
             memory: bool) -> tuple[str | None, ModelCall]:
    """One move call of the query's agent: (the parsed move or None, the call record, its legality not
    yet judged: :meth:`~goalassign.llm.callrecord.ModelCall.moved`)."""
    tpl = move_template()
    messages = [{"role": "user", "content": tpl.render(move_variables(q, memory=memory))}]
    schema = None if dec.structured == "none" else move_schema()
    request = Request(messages, dec.temperature, session.seed, dec.max_tokens, schema, dec.structured,
                      schema_name="move")
    rule = bfs_move(q.neighbours)
    reply, call = session.ask("move", messages, request, agent=q.agent, step=q.t, template=tpl,
                              dry=json.dumps({"move": rule}), dry_notes=("dry run",))
    if call.dry_run:
        return rule, call
    return (parse_move(reply.text) if reply is not None else None), call
