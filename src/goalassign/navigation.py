"""Navigation ``llm``: every agent's language model picks its own move, under the reference rules.

With ``navigation: llm`` (policy ``llm``, execution ``reference``) the ranking
and its resolution are unchanged; only step 3 of the reference rules (the
move, ``docs/semantics.md``) is asked of the model instead of taken from the
BFS rule. At every step every active agent with a target makes one move call
(``templates/move.j2``): its number, cell, target and BFS distance, a 5x5
window around it (obstacles, other agents, free goals, the outside of the
grid), its four neighbours with their legality and their BFS distance to the
target, and the answer format ``{"move": "up"}``. The agents of a step ask at
the same time (in parallel with ``concurrency`` > 1); no agent sees another's
answer.

Legality is exactly the reference step's (:func:`goalassign.episode.step_reference`):

* a move onto an obstacle, off the grid, or onto a cell occupied by an agent
  at the start of the step is **illegal**; ``stay`` is always legal;
* an illegal or unparsable answer is a stay, counted in ``invalid_moves``;
* two agents proposing one cell: the lower-numbered agent moves, the higher one
  stays and that counts as a collision (one per losing agent);
* finishing is unchanged: an agent standing on any unclaimed goal finishes.

An answer is read by :func:`parse_move`: the ``move`` of the first JSON object
that has one, else an answer that is nothing but one of the five words. The
call decodes with the strategy's temperature and seed, a cap of
:data:`MOVE_MAX_TOKENS` tokens and structured output (a JSON schema whose
``move`` is an enum of the five words: ``json_schema`` on api.openai.com,
``json_object`` with the schema elsewhere and on llama-cpp; a strategy's own
``structured`` wins, and ``none`` is free text). It goes through the same
backend, answer cache, call records (``"kind": "move"``, status ``move`` or
``invalid_move``) and failure rules as a ranking call: a request that fails
for good raises :class:`~goalassign.policies.llm.LLMRequestError` (the
episode is an error, never a result). Each episode counts ``nav_calls`` (move
calls asked, cached or not) and ``invalid_moves``; the model calls and tokens
are also in ``calls``, ``cache_hits`` and the token counts, beside the ranking
calls. A dry run answers the BFS rule's move (:func:`bfs_move`).
"""

from __future__ import annotations

import json
import re
from dataclasses import asdict, dataclass
from functools import lru_cache
from importlib import resources
from typing import TYPE_CHECKING, Any

from .distance import UNREACHABLE
from .world import MOVE_NAMES, MOVES, goal_label

if TYPE_CHECKING:
    from .episode import Episode
    from .llm.callrecord import ModelCall
    from .llm.prompt import PromptTemplate
    from .policies.llm import LLMPolicy
    from .spec import StrategySpec

__all__ = ["MOVE_MAX_TOKENS", "MOVE_WORDS", "WINDOW", "MoveDecoding", "Neighbour", "bfs_move", "move_schema",
           "move_template", "neighbourhood", "parse_move", "resolve_move_decoding", "step_llm", "walk_field"]

#: The five answers, in the reference rule's tie order (up, down, left, right), then stay.
MOVE_WORDS: tuple[str, ...] = (*MOVE_NAMES, "stay")
#: Token cap of a move answer ({"move": "right"} and some slack for whitespace).
MOVE_MAX_TOKENS = 32
#: Side of the square window around the agent that the move prompt shows.
WINDOW = 5
ANSWER_FORMAT = '{"move": "up"}'


@dataclass(frozen=True)
class MoveDecoding:
    """How a move call decodes (part of a strategy's fingerprint)."""

    temperature: float
    structured: str
    max_tokens: int

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def resolve_move_decoding(spec: StrategySpec, *, local: bool) -> MoveDecoding:
    """The strategy's temperature, structured output (its own ``structured``, else ``json_object`` on
    llama-cpp and the endpoint's default on openai) and :data:`MOVE_MAX_TOKENS`."""
    from .llm.backends import default_structured
    from .llm.decoding import resolve_decoding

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
    from .llm.prompt import PromptTemplate

    text = resources.files("goalassign.llm").joinpath("templates", "move.j2").read_text("utf-8")
    return PromptTemplate("move", text)


# ----------------------------------------------------------------------------- legality


@dataclass(frozen=True)
class Neighbour:
    """One of an agent's four moves this step.

    ``blocked``: None when the move is legal, else why not (``"obstacle"``, ``"off the grid"``,
    ``"agent N"``: occupied at the start of the step). ``distance``: BFS steps from the cell to the
    agent's target (None: unreachable, or the move is blocked).
    """

    move: str
    cell: tuple[int, int]
    blocked: str | None
    distance: int | None

    @property
    def legal(self) -> bool:
        return self.blocked is None


def walk_field(ep: Episode, i: int) -> Any:
    """The distance field agent ``i`` walks down this step, as the reference step takes it: its target's;
    under ``view_radius`` its belief field of the target, or without a target the distance to the nearest
    cell it has not seen (:meth:`goalassign.views.Beliefs.field`, which also lets the agent look around).
    None: the agent stands still (no target, nothing to explore)."""
    g = int(ep.state.targets[i])
    f = ep.field(g) if g >= 0 else None
    if ep.beliefs is not None:
        f = ep.beliefs.field(i, g, ep.cells[i])
    return f


def neighbourhood(ep: Episode, i: int, occupant: dict[tuple[int, int], int], f: Any) -> list[Neighbour]:
    """Agent ``i``'s four moves, in MOVES order, under the reference blocking rule.

    ``occupant``: the cell of every active agent at the start of the step -> that agent (0-based);
    ``f``: the field it walks down (:func:`walk_field`), for each legal neighbour's distance.
    """
    r, c = ep.cells[i]
    n = ep.state.scenario.size
    free = {cell for _, cell in ep.neighbours((r, c))}  # in the grid and obstacle-free (the reference step's)
    out = []
    for name, (dr, dc) in zip(MOVE_NAMES, MOVES, strict=True):
        cell = (r + dr, c + dc)
        blocked: str | None = None
        if not (0 <= cell[0] < n and 0 <= cell[1] < n):
            blocked = "off the grid"
        elif cell not in free:
            blocked = "obstacle"
        elif cell in occupant:
            blocked = f"agent {occupant[cell] + 1}"
        d = None
        if blocked is None and f is not None:
            v = int(f[cell[0]][cell[1]])
            d = None if v == UNREACHABLE else v
        out.append(Neighbour(name, cell, blocked, d))
    return out


def bfs_move(neighbours: list[Neighbour]) -> str:
    """The reference rule's move: the legal neighbour nearest the target (ties up, down, left, right),
    even if farther than the agent's cell; ``stay`` when no legal neighbour can reach the target."""
    best: Neighbour | None = None
    for nb in neighbours:
        if nb.legal and nb.distance is not None and (best is None or nb.distance < (best.distance or 0)):
            best = nb
    return "stay" if best is None else best.move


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


def move_variables(ep: Episode, i: int, neighbours: list[Neighbour], occupant: dict[tuple[int, int], int],
                   f: Any, memory: bool = True) -> dict[str, Any]:
    """The variables of agent ``i``'s move prompt (see ``templates/move.j2``); ``f``: :func:`walk_field`."""
    st = ep.state
    sc = st.scenario
    n = sc.size
    r0, c0 = ep.cells[i]
    g = int(st.targets[i])
    d0 = int(f[r0][c0])
    distance = None if d0 == UNREACHABLE else d0
    bel = ep.beliefs
    goals = [h for h in st.remaining if bel is None or h in bel.known[i]]
    goal_cells = {(int(sc.goals[h][0]), int(sc.goals[h][1])): goal_label(h) for h in goals}
    walls = sc.obstacles if bel is None else bel.walls[i]
    seen = None if bel is None else bel.seen[i]
    half = WINDOW // 2
    cols = range(c0 - half, c0 + half + 1)
    cells: list[list[str]] = []
    for r in range(r0 + half, r0 - half - 1, -1):  # the highest row first, as on a map
        line = []
        for c in cols:
            if not (0 <= r < n and 0 <= c < n):
                line.append("x")
            elif (r, c) == (r0, c0):
                line.append("Y")
            elif seen is not None and not seen[r, c]:
                line.append("?")
            elif (r, c) in occupant and (bel is None or bel.sees(i, (r0, c0), (r, c))):
                line.append(str(occupant[(r, c)] + 1))
            elif bool(walls[r, c]):
                line.append("#")
            else:
                line.append(goal_cells.get((r, c), "."))
        cells.append(line)
    width = max(2, *(len(x) for line in cells for x in line), *(len(str(c)) for c in cols))

    def label(v: int) -> str:
        return str(v) if 0 <= v < n else "-"

    rows = [r for r in range(r0 + half, r0 - half - 1, -1)]
    lead = max(len(label(r)) for r in rows)
    text = ["col " + " " * lead + " " + " ".join(label(c).rjust(width) for c in cols)]
    for r, line in zip(rows, cells, strict=True):
        text.append(f"row {label(r).rjust(lead)} " + " ".join(x.rjust(width) for x in line))
    target = goal_label(g) if g >= 0 else None
    toward = f"goal {target}" if target is not None else "the nearest cell you have not seen"
    nb_lines = []
    for nb in neighbours:
        if nb.legal:
            nb_lines.append(f"{nb.move}: {_pos(nb.cell)}, free, {_steps(nb.distance)} from there to {toward}")
        elif nb.blocked == "off the grid":
            nb_lines.append(f"{nb.move}: off the grid (illegal)")
        else:
            nb_lines.append(f"{nb.move}: {_pos(nb.cell)}, blocked by {'an obstacle' if nb.blocked == 'obstacle' else nb.blocked} (illegal)")
    nb_lines.append(f"stay: {_pos((r0, c0))}, {_steps(distance)} to {toward}")
    moves = list(st.moves[i][-5:]) if memory else []
    return {
        "agent": i + 1,
        "t": int(st.t),
        "size": n,
        "position": _pos((r0, c0)),
        "target": target,
        "target_pos": _pos((int(sc.goals[g][0]), int(sc.goals[g][1]))) if g >= 0 else None,
        "view_radius": None if bel is None else bel.radius,
        "distance": distance,
        "distance_text": _steps(distance),
        "window": WINDOW,
        "window_text": "\n".join(text),
        "neighbours": [{"move": nb.move, "pos": _pos(nb.cell), "legal": nb.legal, "blocked": nb.blocked,
                        "distance": nb.distance} for nb in neighbours],
        "neighbours_text": "\n".join(nb_lines),
        "legal_text": ", ".join([nb.move for nb in neighbours if nb.legal] + ["stay"]),
        "memory": bool(memory),
        "moves_text": ", ".join(moves) or "none yet",
        "answer_format": ANSWER_FORMAT,
        "move_words": list(MOVE_WORDS),
    }


# ----------------------------------------------------------------------------- the calls


def _ask_move(policy: LLMPolicy, ep: Episode, i: int, neighbours: list[Neighbour],
              occupant: dict[tuple[int, int], int], f: Any) -> tuple[str | None, ModelCall]:
    """One move call of agent ``i``: (the parsed move or None, the call record, its legality not yet judged)."""
    from .llm.backends import Request
    from .llm.cache import cache_key
    from .llm.calls import complete_cached

    tpl = move_template()
    prompt = tpl.render(move_variables(ep, i, neighbours, occupant, f, memory=policy.options.memory))
    messages = [{"role": "user", "content": prompt}]
    dec = policy.move_decoding
    assert dec is not None, "the strategy's navigation is not 'llm'"
    schema = None if dec.structured == "none" else move_schema()
    seed = policy.call_seed()
    params: dict[str, Any] = {"kind": "move", "temperature": dec.temperature, "seed": seed,
                              "max_tokens": dec.max_tokens, "structured": dec.structured, "schema": schema}
    call = policy.call_record("move", agent=i, step=int(ep.state.t), round=1,
                              parameters={k: v for k, v in params.items() if k != "schema"}, messages=messages,
                              template=tpl)
    if policy.runtime.dry_run:
        rule = bfs_move(neighbours)
        return rule, call.dry(response=json.dumps({"move": rule}), notes=("dry run",))
    backend = policy.backend
    ident = backend.identity()
    key = cache_key(ident, params, messages)
    done = complete_cached(backend, policy.cache, key,
                           Request(messages, dec.temperature, seed, dec.max_tokens, schema, dec.structured,
                                   schema_name="move"), backend_name=policy.backend_name)
    move = parse_move(done.reply.text) if done.reply is not None else None
    return move, call.answered(done, identity=ident, cache_key=key)


def ask_moves(ep: Episode, fields: dict[int, Any], occupant: dict[tuple[int, int], int]) -> dict[int, str]:
    """Each agent of ``fields`` (active, with a field to walk down: :func:`walk_field`) asks its model for a
    move; returns agent -> the move it makes, an illegal or unparsable answer already turned into ``stay``
    (and counted)."""
    from .policies.llm import LLMPolicy, LLMRequestError

    policy = ep.policy
    if not isinstance(policy, LLMPolicy):
        raise TypeError(f"navigation 'llm' needs an LLM policy, not {policy.name!r}")
    agents = list(fields)
    if not agents:
        return {}
    if not policy.runtime.dry_run:
        _ = policy.backend  # made here, once (as rank_many does)
    hoods = {i: neighbourhood(ep, i, occupant, fields[i]) for i in agents}

    def one(i: int) -> tuple[str | None, ModelCall]:
        return _ask_move(policy, ep, i, hoods[i], occupant, fields[i])

    results = policy.map_agents(one, agents)
    out: dict[int, str] = {}
    failed = []
    for i, (move, call) in zip(agents, results, strict=True):  # agent order: records are deterministic
        legal = move is not None and (move == "stay" or hoods[i][MOVE_NAMES.index(move)].legal)
        call = call.moved(move, legal)
        policy.note(call)
        policy.count("nav_calls")
        if call.error is not None:
            failed.append(call)
            continue
        if not legal:
            policy.count("invalid_moves")
        out[i] = "stay" if move is None or not legal else move
    if failed:
        first = failed[0]
        raise LLMRequestError(f"{len(failed)} move request(s) failed at t={first.step} (agent {first.agent}, "
                              f"{policy.backend_name}): {first.error}")
    return out


def step_llm(ep: Episode, agents: list[int]) -> int:
    """Steps 3 and 4 of the reference rules with the moves from the agents' models; returns the collisions.

    The same blocking and collision rules as :func:`goalassign.episode.step_reference`: cells occupied
    at the start of the step are blocked, and on a same-cell proposal the lower-numbered agent moves.
    """
    from .episode import collide

    occupant = {ep.cells[i]: i for i in agents}  # cells occupied at the start of the step
    fields = {i: walk_field(ep, i) for i in agents}
    moves = ask_moves(ep, {i: f for i, f in fields.items() if f is not None}, occupant)
    proposals: dict[int, tuple[tuple[int, int], int]] = {}
    for i in agents:
        move = moves.get(i, "stay")  # nothing to walk toward: stand still, as the reference rule
        if move != "stay":
            m = MOVE_NAMES.index(move)
            proposals[i] = ((ep.cells[i][0] + MOVES[m][0], ep.cells[i][1] + MOVES[m][1]), m)
    return collide(ep, agents, proposals)
