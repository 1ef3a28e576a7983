"""From a model's text to a complete ranking: the ``lenient`` reader (``answers: lenient``, the default).
No answer text ever raises. The reference code's own readers, which neither repair nor complete a
ranking, are :mod:`goalassign.llm.answers` (``answers: reference`` and ``reference-ollama``).

The answer is a JSON object ``{"reasoning": str, "explanation": str,
"ranking": ["B", "A", ...]}``, bare, in a Markdown fence (the paper's form) or
somewhere in free text. Fenced blocks are read first, then the whole text; the
first object that carries a ranking wins, so an earlier object without one
(``{"1": "B"}`` in the prose) never hides the answer after it. Goal labels are
normalised (``"goal b"``, ``"B)"``, ``"(b)"`` -> ``B``); unknown, already
claimed and duplicate goals are dropped, and missing goals are appended in
distance order (ties by letter). The status says what happened:

``ok``         the ranking was complete and clean (label normalisation aside)
``repaired``   something was dropped or appended, or the JSON had to be salvaged
``fallback``   nothing usable: the ranking is the distance order, or with
               ``on_bad_answer="random"`` one seeded random unclaimed goal (the
               reference code's rule)
``truncated``  the model stopped at its token cap (``finish_reason: length``);
               whatever could be read is used, completed as above

Any text is safe: deeply nested brackets, megabytes of prose and binary noise
give one of these statuses, never an exception. The search is bounded
(:data:`MAX_TEXT`, :data:`MAX_STARTS`, :data:`MAX_ITEMS`).
"""

from __future__ import annotations

import json
import re
from collections.abc import Sequence
from typing import Any

from ..state import Ranking
from ..vocab import RankStatus
from ..world import goal_index, goal_label

#: Characters of an answer that are searched (the rest is ignored and noted).
MAX_TEXT = 200_000
#: Opening braces tried as the start of a JSON object, per candidate text.
MAX_STARTS = 400
#: Ranking items read from one answer.
MAX_ITEMS = 1_000

_FENCE = re.compile(r"```[ \t]*(?:json|JSON)?[ \t]*\n?(.*?)```", re.S)
_LABEL = re.compile(r"^\s*(?:goal\s*[:#]?\s*)?[(\[{'\"]?\s*([A-Za-z]{1,3})(?![A-Za-z])", re.I)
_SALVAGE = re.compile(r"[\"']?ranking[\"']?\s*[:=]\s*\[([^\]]{0,20000})", re.I)
_CURLY = str.maketrans({"\u201c": '"', "\u201d": '"', "\u2018": "'", "\u2019": "'", "\u00ab": '"', "\u00bb": '"'})
_RANKING_KEYS = ("ranking", "rankings", "goals")
_OPENERS = re.compile(r"[\[{]")


def _decode_at(dec: json.JSONDecoder, s: str, i: int) -> tuple[Any, int] | None:
    try:  # json's scanner raises RecursionError on very deep nesting: treated as invalid JSON
        return dec.raw_decode(s, i)
    except (ValueError, RecursionError):
        return None


def _has_ranking(obj: dict[str, Any]) -> bool:
    return any(str(k).lower() in _RANKING_KEYS for k in obj)


def _with_ranking(obj: Any, depth: int = 0) -> dict[str, Any] | None:
    """``obj`` or a dict nested in it (breadth first, bounded) that has a ranking key."""
    if depth > 3:
        return None
    if isinstance(obj, dict):
        if _has_ranking(obj):
            return obj
        values: list[Any] = list(obj.values())
    elif isinstance(obj, list):
        values = obj
    else:
        return None
    for v in values[:50]:
        hit = _with_ranking(v, depth + 1)
        if hit is not None:
            return hit
    return None


def _objects(text: str) -> tuple[dict[str, Any] | None, dict[str, Any] | None]:
    """(first object with a ranking, first object at all) among the JSON values in ``text``."""
    dec = json.JSONDecoder()
    first: dict[str, Any] | None = None
    i = 0
    tries = 0
    while tries < MAX_STARTS:
        m = _OPENERS.search(text, i)
        if m is None:
            break
        start = m.start()
        tries += 1
        got = _decode_at(dec, text, start)
        if got is None:
            i = start + 1
            continue
        obj, end = got
        hit = _with_ranking(obj)
        if hit is not None:
            return hit, first
        if first is None and isinstance(obj, dict):
            first = obj
        i = max(end, start + 1)
    return None, first


def extract_json(text: str) -> tuple[dict[str, Any] | None, list[str]]:
    """The answer object in ``text`` (one with a ranking if any) and notes on how it was found."""
    notes: list[str] = []
    if len(text) > MAX_TEXT:
        text = text[:MAX_TEXT]
        notes.append(f"answer cut to its first {MAX_TEXT} characters")
    fences = [m.group(1) for m in _FENCE.finditer(text)][:20]
    fallback: dict[str, Any] | None = None
    for attempt in (0, 1):
        for cand in [*fences, text]:
            hit, first = _objects(cand)
            if hit is not None:
                return hit, notes
            fallback = fallback or first
        fixed = [c.translate(_CURLY) for c in fences]
        fixed_text = text.translate(_CURLY)
        if attempt == 1 or (fixed == fences and fixed_text == text):
            break
        fences, text = fixed, fixed_text
        notes.append("curly quotes replaced")
    if fallback is not None and "curly quotes replaced" in notes:
        notes.remove("curly quotes replaced")
    return fallback, notes


def normalise_label(item: Any) -> str | None:
    """``"goal b"``, ``"B)"``, ``"(b)"``, ``{"goal": "b"}`` -> ``"B"``; None if no label."""
    for _ in range(4):  # {"goal": {"letter": "b"}}: a few levels, never unbounded
        if not isinstance(item, dict):
            break
        key = next((k for k in ("goal", "letter", "label", "id", "name") if k in item), None)
        if key is None:
            return None
        item = item[key]
    if not isinstance(item, str):
        return None
    m = _LABEL.match(item[:100])
    return m.group(1).upper() if m else None


def _items(value: Any) -> list[Any] | None:
    if isinstance(value, list):
        return value[:MAX_ITEMS]
    if isinstance(value, str):
        return [p for p in re.split(r"[,;>\s]+|->", value[:10_000]) if p.strip()][:MAX_ITEMS]
    return None


def _text_field(v: Any) -> str | None:
    if v is None or isinstance(v, str):
        return v
    try:
        return json.dumps(v)[:10_000]
    except (TypeError, ValueError, RecursionError):
        return str(type(v).__name__)


def parse_answer(text: str | None, remaining: Sequence[int], n_goals: int, fallback: Sequence[int], *,
                 truncated: bool = False, bad_answer: Sequence[int] | None = None) -> Ranking:
    """A :class:`Ranking` of ``remaining`` from the model's ``text``; never raises.

    ``n_goals`` is the number of goals of the world (to tell claimed goals from
    unknown ones); ``fallback`` is the distance order of ``remaining``, used to
    complete a partial ranking. ``bad_answer`` is the ranking used when nothing
    is usable (default: ``fallback``; one random goal under
    ``on_bad_answer="random"``). ``truncated``: the model hit its token cap.
    """
    try:
        return _parse(text, remaining, n_goals, fallback, truncated, bad_answer)
    except Exception as exc:  # pragma: no cover - a last guard: a bad answer never stops a run
        goals = list(fallback if bad_answer is None else bad_answer)
        return Ranking(goals, "truncated" if truncated else "fallback",
                       notes=(f"unparsable: {type(exc).__name__}",))


def _kept(raw_items: list[Any], rem_set: set[int], n_goals: int, notes: list[str]) -> tuple[list[int], list[str]]:
    """The goals of ``raw_items`` that are unclaimed, each once, in order, and what was dropped (a note is
    added to ``notes`` when a label had to be normalised)."""
    goals: list[int] = []
    dropped: list[str] = []
    for item in raw_items:
        lab = normalise_label(item)
        if lab is None:
            dropped.append(str(item)[:40])
            continue
        if isinstance(item, str) and item.strip() != lab and "labels normalised" not in notes:
            notes.append("labels normalised")
        g = goal_index(lab)
        if g not in rem_set:
            dropped.append(f"{lab} (claimed)" if g < n_goals else f"{lab} (unknown)")
            continue
        if g in goals:
            dropped.append(f"{lab} (duplicate)")
            continue
        goals.append(g)
    return goals, dropped


def _parse(text: str | None, remaining: Sequence[int], n_goals: int, fallback: Sequence[int], truncated: bool,
           bad_answer: Sequence[int] | None) -> Ranking:
    rem = [int(g) for g in remaining]
    rem_set = set(rem)
    notes: list[str] = []
    info: dict[str, str | None] = {"reasoning": None, "explanation": None}
    raw_items: list[Any] | None = None
    salvaged = False
    if text and not isinstance(text, str):
        text = str(text)
    if text:
        obj, notes = extract_json(text)
        if obj is not None:
            lower = {str(k).lower(): v for k, v in obj.items()}
            for key in ("reasoning", "explanation"):
                info[key] = _text_field(lower.get(key))
            value = next((lower[k] for k in _RANKING_KEYS if k in lower), None)
            raw_items = _items(value)
            if raw_items is None:
                notes.append("no ranking field")
        if raw_items is None:
            m = _SALVAGE.search(text[:MAX_TEXT].translate(_CURLY))
            if m:
                raw_items = [p for p in re.split(r"[,\s]+", m.group(1)) if p.strip()][:MAX_ITEMS]
                salvaged = True
                notes.append("ranking salvaged from invalid JSON")
            elif obj is None:
                notes.append("no JSON object")
    else:
        notes.append("empty answer")
    if truncated:
        notes.append("stopped at the token cap (finish_reason: length)")

    goals, dropped = _kept(raw_items or [], rem_set, n_goals, notes)
    status: RankStatus
    if not goals:
        status = "fallback"
        goals = list(fallback if bad_answer is None else bad_answer)
        if bad_answer is not None:
            notes.append("nothing usable: one random unclaimed goal")
    else:
        missing = [g for g in fallback if g not in goals]
        status = "repaired" if (dropped or missing or salvaged or "curly quotes replaced" in notes) else "ok"
        if missing:
            notes.append("completed by distance: " + ", ".join(goal_label(g) for g in missing))
            goals.extend(missing)
    if truncated:
        status = "truncated"
    if dropped:
        notes.append("dropped: " + ", ".join(dropped[:20]) + (" ..." if len(dropped) > 20 else ""))
    return Ranking(goals, status, info["reasoning"], info["explanation"], tuple(notes))
