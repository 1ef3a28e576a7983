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

Legality is exactly the reference step's (the reference execution model):

* a move onto an obstacle, off the grid, or onto a cell occupied by an agent
  at the start of the step is **illegal**; ``stay`` is always legal;
* an illegal or unparsable answer is a stay, counted in ``invalid_moves``;
* two agents proposing one cell: the lower-numbered agent moves, the higher one
  stays and that counts as a collision (one per losing agent);
* finishing is unchanged: an agent standing on any unclaimed goal finishes.

This module is the execution side: it builds each agent's typed
:class:`~goalassign.state.MoveQuery` from the episode (its cell, target,
distance, window and the four :class:`~goalassign.state.Neighbour` moves with
their legality), asks the policy for the moves
(:meth:`goalassign.policies.base.Policy.choose_moves`), applies them and
resolves the collisions. The model call, its prompt and its answer live in
:mod:`goalassign.llm.moves`: an answer is read by
:func:`~goalassign.llm.moves.parse_move`: the ``move`` of the first JSON object
that has one, else an answer that is nothing but one of the five words. The
call decodes with the strategy's temperature and seed, a cap of
:data:`~goalassign.llm.moves.MOVE_MAX_TOKENS` tokens and structured output (a JSON schema whose
``move`` is an enum of the five words: ``json_schema`` on api.openai.com,
``json_object`` with the schema elsewhere and on llama-cpp; a strategy's own
``structured`` wins, and ``none`` is free text). It goes through the same
backend, answer cache, call records (``"kind": "move"``, status ``move`` or
``invalid_move``) and failure rules as a ranking call: a request that fails
for good raises :class:`~goalassign.policies.llm.LLMRequestError` (the
episode is an error, never a result). Each episode counts ``nav_calls`` (move
calls asked, cached or not) and ``invalid_moves``; the model calls and tokens
are also in ``calls``, ``cache_hits`` and the token counts, beside the ranking
calls. A dry run answers the BFS rule's move (:func:`~goalassign.state.bfs_move`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from ..distance import UNREACHABLE
from ..state import MoveQuery, Neighbour, bfs_move
from ..world import MOVE_NAMES, MOVES, goal_label

if TYPE_CHECKING:
    from .episode import Episode

__all__ = ["WINDOW", "Neighbour", "bfs_move", "move_query", "neighbourhood", "step_llm", "walk_field", "window"]

#: Side of the square window around the agent that the move prompt shows.
WINDOW = 5


def walk_field(ep: Episode, i: int) -> Any:
    """The distance field agent ``i`` walks down this step, as the reference step takes it: its target's;
    under ``view_radius`` its belief field of the target, or without a target the distance to the nearest
    cell it has not seen (the beliefs' ``field``, which also lets the agent look around).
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


def window(ep: Episode, i: int, occupant: dict[tuple[int, int], int]) -> tuple[tuple[str, ...], ...]:
    """The :data:`WINDOW` x :data:`WINDOW` cells around agent ``i`` as it sees them, the highest row
    first (symbols as :class:`~goalassign.state.MoveQuery` lists them); under a view radius only what
    its beliefs hold: the goals it knows, the walls and cells it has seen, the agents in sight."""
    st = ep.state
    sc = st.scenario
    n = sc.size
    r0, c0 = ep.cells[i]
    bel = ep.beliefs
    goals = [h for h in st.remaining if bel is None or h in bel.known[i]]
    goal_cells = {(int(sc.goals[h][0]), int(sc.goals[h][1])): goal_label(h) for h in goals}
    walls = sc.obstacles if bel is None else bel.walls[i]
    seen = None if bel is None else bel.seen[i]
    half = WINDOW // 2
    cells: list[tuple[str, ...]] = []
    for r in range(r0 + half, r0 - half - 1, -1):  # the highest row first, as on a map
        line = []
        for c in range(c0 - half, c0 + half + 1):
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
        cells.append(tuple(line))
    return tuple(cells)


def move_query(ep: Episode, i: int, occupant: dict[tuple[int, int], int], f: Any) -> MoveQuery:
    """What agent ``i`` sees for its move this step; ``f``: the field it walks down (:func:`walk_field`)."""
    st = ep.state
    sc = st.scenario
    r0, c0 = ep.cells[i]
    g = int(st.targets[i])
    d0 = int(f[r0][c0])
    return MoveQuery(
        agent=i, t=int(st.t), size=sc.size, cell=(r0, c0), target=g,
        target_cell=(int(sc.goals[g][0]), int(sc.goals[g][1])) if g >= 0 else None,
        distance=None if d0 == UNREACHABLE else d0,
        view_radius=None if ep.beliefs is None else ep.beliefs.radius,
        neighbours=tuple(neighbourhood(ep, i, occupant, f)), window=window(ep, i, occupant),
        recent=tuple(st.moves[i][-5:]),
    )


def step_llm(ep: Episode, agents: list[int]) -> int:
    """Steps 3 and 4 of the reference rules with the moves from the agents' models; returns the collisions.

    The same blocking and collision rules as the reference step: cells occupied at the start of the
    step are blocked, and on a same-cell proposal the lower-numbered agent moves.
    """
    from .rules import collide

    occupant = {ep.cells[i]: i for i in agents}  # cells occupied at the start of the step
    fields = {i: walk_field(ep, i) for i in agents}
    asking = [i for i in agents if fields[i] is not None]  # nothing to walk toward: stand still
    queries = [move_query(ep, i, occupant, fields[i]) for i in asking]
    moves = dict(zip(asking, ep.policy.choose_moves(queries), strict=True)) if queries else {}
    proposals: dict[int, tuple[tuple[int, int], int]] = {}
    for i in agents:
        move = moves.get(i, "stay")
        if move != "stay":
            m = MOVE_NAMES.index(move)
            proposals[i] = ((ep.cells[i][0] + MOVES[m][0], ep.cells[i][1] + MOVES[m][1]), m)
    return collide(ep, agents, proposals)
