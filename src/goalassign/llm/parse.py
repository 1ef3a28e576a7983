"""From a model's text to a complete ranking. A bad answer never stops a run.

The answer is a JSON object ``{"reasoning": str, "explanation": str,
"ranking": ["B", "A", ...]}``, bare or in a Markdown fence or somewhere in
the text (the first ``{...}`` that parses). Goal labels are normalised
(``"goal b"``, ``"B)"``, ``"(b)"`` -> ``B``); unknown, already claimed and
duplicate goals are dropped, and missing goals are appended in distance order
(ties by letter). The status says what happened:

``ok``        the ranking was complete and clean (label normalisation aside)
``repaired``  something was dropped or appended, or the JSON had to be salvaged
``fallback``  nothing usable: the ranking is the distance order
"""

from __future__ import annotations

import json
import re
from collections.abc import Sequence
from typing import Any

from ..policies.base import Ranking, RankStatus
from ..world import goal_index, goal_label

_FENCE = re.compile(r"```(?:json|JSON)?\s*(.*?)```", re.S)
_LABEL = re.compile(r"^\s*(?:goal\s*[:#]?\s*)?[(\[{'\"]?\s*([A-Za-z]{1,3})(?![A-Za-z])", re.I)
_SALVAGE = re.compile(r"[\"']?ranking[\"']?\s*[:=]\s*\[([^\]]*)", re.I)
_CURLY = str.maketrans({"\u201c": '"', "\u201d": '"', "\u2018": "'", "\u2019": "'", "\u00ab": '"', "\u00bb": '"'})


def extract_json(text: str) -> tuple[dict[str, Any] | None, list[str]]:
    """The first JSON object in ``text`` and notes on how it was found."""
    notes: list[str] = []
    candidates = [m.group(1) for m in _FENCE.finditer(text)] + [text]
    for attempt in (0, 1):
        for cand in candidates:
            obj = _first_object(cand)
            if obj is not None:
                return obj, notes
        if attempt == 0:
            fixed = [c.translate(_CURLY) for c in candidates]
            if fixed == candidates:
                break
            candidates = fixed
            notes.append("curly quotes replaced")
    return None, notes


def _first_object(text: str) -> dict[str, Any] | None:
    s = text.strip()
    try:
        obj = json.loads(s)
        if isinstance(obj, dict):
            return obj
    except ValueError:
        pass
    dec = json.JSONDecoder()
    i = s.find("{")
    while i >= 0:
        try:
            obj, _ = dec.raw_decode(s, i)
            if isinstance(obj, dict):
                return obj
        except ValueError:
            pass
        i = s.find("{", i + 1)
    return None


def normalise_label(item: Any) -> str | None:
    """``"goal b"``, ``"B)"``, ``"(b)"``, ``{"goal": "b"}`` -> ``"B"``; None if no label."""
    if isinstance(item, dict):
        for key in ("goal", "letter", "label", "id", "name"):
            if key in item:
                return normalise_label(item[key])
        return None
    if not isinstance(item, str):
        return None
    m = _LABEL.match(item)
    return m.group(1).upper() if m else None


def _items(value: Any) -> list[Any] | None:
    if isinstance(value, list):
        return value
    if isinstance(value, str):
        parts = [p for p in re.split(r"[,;>\s]+|->", value) if p.strip()]
        return parts
    return None


def parse_answer(text: str | None, remaining: Sequence[int], n_goals: int, fallback: Sequence[int]) -> Ranking:
    """A complete :class:`Ranking` of ``remaining`` from the model's ``text``.

    ``n_goals`` is the number of goals of the world (to tell claimed goals from
    unknown ones); ``fallback`` is the distance order of ``remaining``, used to
    complete a partial ranking and as the whole ranking when nothing is usable.
    """
    rem = [int(g) for g in remaining]
    rem_set = set(rem)
    notes: list[str] = []
    info: dict[str, Any] = {"reasoning": None, "explanation": None}
    raw_items: list[Any] | None = None
    salvaged = False
    if text:
        obj, notes = extract_json(text)
        if obj is not None:
            lower = {str(k).lower(): v for k, v in obj.items()}
            for key in ("reasoning", "explanation"):
                v = lower.get(key)
                info[key] = v if isinstance(v, str) or v is None else json.dumps(v)
            raw_items = _items(lower.get("ranking", lower.get("rankings", lower.get("goals"))))
            if raw_items is None:
                notes.append("no ranking field")
        else:
            m = _SALVAGE.search(text.translate(_CURLY))
            if m:
                raw_items = [p for p in re.split(r"[,\s]+", m.group(1)) if p.strip()]
                salvaged = True
                notes.append("ranking salvaged from invalid JSON")
            else:
                notes.append("no JSON object")
    else:
        notes.append("empty answer")

    goals: list[int] = []
    dropped: list[str] = []
    for item in raw_items or []:
        lab = normalise_label(item)
        if lab is None:
            dropped.append(str(item))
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

    status: RankStatus
    if not goals:
        status = "fallback"
        goals = list(fallback)
    else:
        missing = [g for g in fallback if g not in goals]
        status = "repaired" if (dropped or missing or salvaged or "curly quotes replaced" in notes) else "ok"
        if missing:
            notes.append("completed by distance: " + ", ".join(goal_label(g) for g in missing))
            goals.extend(missing)
    if dropped:
        notes.append("dropped: " + ", ".join(dropped))
    info["notes"] = notes
    return Ranking(goals, status, info)
