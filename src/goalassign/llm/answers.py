"""How a model's answer text becomes a ranking: the reference code's two readers, or ours.

A strategy's ``answers`` option picks the reader (:func:`read_answer`):

``reference``         the reference code's GPT-4.1 agents (``agents/agent_rank_priority_bfs.py``,
                      ``agent_rank_once_bfs.py``, ``agent_final_no_distances.py``), step by step:

                      1. the JSON text is the ``{...}`` of the first ```` ```json ```` fence whose
                         shortest ``{...}`` is followed by the closing fence (the regular expression
                         :data:`FENCE`); without one, everything from the first ``{`` to the end;
                      2. ``json.loads`` of it; ``reasoning`` and ``explanation`` (default ``""``) must
                         be strings (``.strip()`` is called on them); ``ranking`` (default ``[]``) is
                         iterated and its string items are kept, stripped and upper-cased;
                      3. only letters of goals still on the board are kept, each once, in order;
                      4. if nothing is left (or any step above raised), **one** random goal still on
                         the board (seeded here; unseeded in the reference).

``reference-ollama``  the reference code's LLaVA agent (``agents/agent_priority_bfs_ollama.py``
                      with ``core/request.py``'s Ollama call, which strips and lower-cases the
                      reply): the same, except that the JSON text is the first fence's ``{...}`` or
                      else the **whole** reply (no ``{`` search), with line breaks turned into
                      spaces and runs of whitespace collapsed to one space before ``json.loads``.

``lenient``           ours (:func:`goalassign.llm.parse.parse_answer`): every fence and object is
                      searched, curly quotes and labels repaired, and a partial ranking completed
                      in distance order.

Under the two reference readers a partial ranking stays partial: serial
dictatorship (:mod:`goalassign.protocol`) then leaves an agent whose listed goals
are all taken without a target (-1), and the step rules make it stand still
(under rank once for good). Their statuses:

``ok``         every goal still on the board is ranked (dropped items are noted)
``partial``    at least one goal is ranked, not all
``fallback``   nothing usable: the ranking is the one random goal; the notes say why and which
               goal, and the call record keeps the raw text
``truncated``  the model stopped at its token cap; read the same way (the notes say how)

No text raises. The only bound is :data:`goalassign.llm.parse.MAX_TEXT`: a
longer answer is read from its first characters (the reference code read all of
it), so a pathological text cannot make the fence search quadratic.
"""

from __future__ import annotations

import json
import re
from collections.abc import Sequence
from typing import Any

from ..state import Ranking
from ..vocab import RankStatus
from ..world import goal_label
from .parse import MAX_TEXT, parse_answer

__all__ = ["ANSWER_MODES", "FENCE", "read_answer", "read_reference", "reference_fields"]

#: The values of a strategy's ``answers`` option.
ANSWER_MODES: tuple[str, ...] = ("reference", "reference-ollama", "lenient")
#: The reference code's fence: the shortest ``{...}`` after ```` ```json ```` that the closing fence follows.
FENCE = re.compile(r"```json\s*(\{.*?\})\s*```", re.DOTALL)
_SPACES = re.compile(r"\s+")


def reference_fields(text: str, *, ollama: bool = False) -> tuple[list[str], str, str, str | None]:
    """``(ranking items, explanation, reasoning, error)`` as the reference code reads ``text``.

    ``ranking items`` are the stripped, upper-cased string items of ``ranking``;
    on any failure they are ``[]``, the two texts ``""`` and ``error`` says what
    failed (None on success). ``ollama``: the LLaVA agent's variant.
    """
    try:
        if ollama:
            text = text.strip().lower()  # core/request.py: the Ollama reply, stripped and lower-cased
            m = FENCE.search(text)
            raw = m.group(1) if m else text
            raw = _SPACES.sub(" ", raw.replace("\n", " ").replace("\r", " ").strip())
        else:
            m = FENCE.search(text)
            raw = m.group(1) if m else text[text.index("{"):]
        parsed: Any = json.loads(raw)
        reasoning = parsed.get("reasoning", "").strip()
        explanation = parsed.get("explanation", "").strip()
        items = [g.strip().upper() for g in parsed.get("ranking", []) if isinstance(g, str)]
    except Exception as exc:  # the reference caught every exception here and returned nothing
        return [], "", "", f"{type(exc).__name__}: {str(exc)[:200]}"
    return items, str(explanation), str(reasoning), None


def read_reference(text: str | None, remaining: Sequence[int], random_goal: int | None, *, ollama: bool = False,
                   truncated: bool = False) -> Ranking:
    """The reference code's reading of ``text`` into a ranking of ``remaining`` (see the module docstring).

    ``random_goal`` is the goal (one of ``remaining``) that a fallback takes (None: ``remaining`` is
    empty, as an agent that has seen no goal yet may find it; the fallback is then no goal);
    ``truncated``: the model hit its token cap.
    """
    notes: list[str] = []
    body = "" if text is None else str(text)
    if len(body) > MAX_TEXT:
        body = body[:MAX_TEXT]
        notes.append(f"answer cut to its first {MAX_TEXT} characters")
    items, explanation, reasoning, error = reference_fields(body, ollama=ollama)
    if error is not None:
        notes.append(f"not read: {error}")
    on_board = {goal_label(int(g)): int(g) for g in remaining}
    goals: list[int] = []
    dropped: list[str] = []
    for lab in items:
        g = on_board.get(lab)
        if g is None or g in goals:
            dropped.append(f"{lab[:20]!r}" + (" (duplicate)" if g is not None else " (not a goal on the board)"))
            continue
        goals.append(g)
    if dropped:
        notes.append("dropped: " + ", ".join(dropped[:20]) + (" ..." if len(dropped) > 20 else ""))
    status: RankStatus
    if not goals:
        status = "fallback"
        goals = [] if random_goal is None else [int(random_goal)]
        notes.append("nothing usable: " + ("no goal on the board" if random_goal is None else
                                           f"one random goal still on the board, {goal_label(int(random_goal))}"))
    elif len(goals) < len(on_board):
        status = "partial"
        notes.append("partial: " + ", ".join(sorted(set(on_board) - {goal_label(g) for g in goals})) + " not ranked")
    else:
        status = "ok"
    if truncated:
        notes.append(f"stopped at the token cap (finish_reason: length); read as {status}")
        status = "truncated"
    return Ranking(goals, status, reasoning, explanation, tuple(notes))


def read_answer(mode: str, text: str | None, remaining: Sequence[int], n_goals: int, fallback: Sequence[int], *,
                random_goal: int | None, truncated: bool = False, bad_answer: Sequence[int] | None = None) -> Ranking:
    """The ranking that the reader ``mode`` (one of :data:`ANSWER_MODES`) makes of ``text``.

    ``fallback`` (the distance order) and ``bad_answer`` serve ``lenient``
    (:func:`goalassign.llm.parse.parse_answer`); ``random_goal`` serves the two
    reference readers. Never raises on any text.
    """
    if mode == "lenient":
        return parse_answer(text, remaining, n_goals, fallback, truncated=truncated, bad_answer=bad_answer)
    if mode not in ("reference", "reference-ollama"):
        raise ValueError(f"unknown answers mode {mode!r}: give one of {', '.join(ANSWER_MODES)}")
    return read_reference(text, remaining, random_goal, ollama=mode == "reference-ollama", truncated=truncated)
