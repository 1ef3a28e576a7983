"""The reference code's answer readers (answers: reference, reference-ollama), case by case.

Each case is an answer in one of the forms the audit of issue 18 lists (curly
letters, labels, trailing prose, no fence, cut off, lower case, duplicates,
partial lists, goals already taken, and the LLaVA reader's own cases), with the
ranking each reader must make of it. Goals 0..3 are A..D; ``REMAINING`` leaves
C claimed, so a C in an answer is a goal no longer on the board.
"""

from __future__ import annotations

import json

import pytest

from goalassign.llm.answers import ANSWER_MODES, read_answer, read_reference, reference_fields

REMAINING = [0, 1, 3]  # A, B, D on the board; C claimed
RANDOM = 3  # the fallback's goal: D


def fenced(obj: object, before: str = "Thinking it over.\n", after: str = "\nThat is my answer.") -> str:
    return f"{before}```json\n{json.dumps(obj)}\n```{after}"


def answer(ranking: object, **extra: object) -> dict[str, object]:
    return {"reasoning": "step by step", "explanation": "the team finishes first", "ranking": ranking, **extra}


# name: (text, letters by `reference`, status, letters by `reference-ollama`, status)
CASES: dict[str, tuple[str, str, str, str, str]] = {
    "clean, fenced": (fenced(answer(["B", "A", "D"])), "BAD", "ok", "BAD", "ok"),
    "curly letters": ('```json\n{"reasoning": "r", "explanation": "e", "ranking": [\u201cB\u201d, \u201cA\u201d]}\n```',
                      "D", "fallback", "D", "fallback"),
    "curly letters inside straight quotes": (fenced(answer(["\u201cB\u201d", "A"])), "A", "partial", "A", "partial"),
    "labels": (fenced(answer(["Goal B", "Goal A", "Goal D"])), "D", "fallback", "D", "fallback"),
    "JSON then prose, no fence": (json.dumps(answer(["B", "A", "D"])) + "\nI hope this helps.",
                                  "D", "fallback", "D", "fallback"),
    "no fence, prose before": ("My ranking: " + json.dumps(answer(["A", "D", "B"])), "ADB", "ok", "D", "fallback"),
    "bare JSON": (json.dumps(answer(["A", "D", "B"])), "ADB", "ok", "ADB", "ok"),
    "cut off": ('```json\n{"reasoning": "first I count the steps", "ranking": ["B", "A"', "D", "fallback",
                "D", "fallback"),
    "lower case": (fenced(answer(["b", " a ", "d"])), "BAD", "ok", "BAD", "ok"),
    "duplicates": (fenced(answer(["B", "B", "A", "b"])), "BA", "partial", "BA", "partial"),
    "partial list": (fenced(answer(["D"])), "D", "partial", "D", "partial"),
    "goals already taken": (fenced(answer(["C", "A"])), "A", "partial", "A", "partial"),
    "only goals taken or unknown": (fenced(answer(["C", "E", "Z"])), "D", "fallback", "D", "fallback"),
    "empty ranking": (fenced(answer([])), "D", "fallback", "D", "fallback"),
    "no ranking key": (fenced({"reasoning": "r", "explanation": "e", "choice": "A"}), "D", "fallback", "D",
                       "fallback"),
    "ranking as a string": (fenced(answer("B, A")), "BA", "partial", "BA", "partial"),
    "numbers among the letters": (fenced(answer([1, "A", None, "B"])), "AB", "partial", "AB", "partial"),
    "reasoning not a string": (fenced(answer(["A", "B", "D"], reasoning=None)), "D", "fallback", "D", "fallback"),
    "upper-case fence": ('```JSON\n{"reasoning": "r", "explanation": "e", "ranking": ["B", "A", "D"]}\n```',
                         "D", "fallback", "BAD", "ok"),
    "capitalised key": (fenced({"Reasoning": "r", "Ranking": ["B", "A", "D"]}), "D", "fallback", "BAD", "ok"),
    "line break inside a string": ('```json\n{"reasoning": "first\nthen", "explanation": "e", "ranking": ["A"]}\n```',
                                   "D", "fallback", "A", "partial"),
    "first fence has no ranking": (fenced({"note": 1}, after="\n") + fenced(answer(["A", "B", "D"])), "D",
                                   "fallback", "D", "fallback"),
    "shortest object before the closing fence": (
        '```json\n{"reasoning": "r", "ranking": ["B"]} {"x": 1}\n```', "D", "fallback", "D", "fallback"),
    "not JSON at all": ("I would go to goal B, then A.", "D", "fallback", "D", "fallback"),
    "empty": ("", "D", "fallback", "D", "fallback"),
}


def letters(goals: list[int]) -> str:
    return "".join("ABCD"[g] for g in goals)


@pytest.mark.parametrize("name", sorted(CASES))
def test_reference_readers(name: str) -> None:
    text, ref, ref_status, oll, oll_status = CASES[name]
    got = read_reference(text, REMAINING, RANDOM)
    assert (letters(got.goals), got.status) == (ref, ref_status), got.notes
    got = read_reference(text, REMAINING, RANDOM, ollama=True)
    assert (letters(got.goals), got.status) == (oll, oll_status), got.notes


def test_a_fallback_says_why_and_which_goal() -> None:
    got = read_reference(CASES["labels"][0], REMAINING, RANDOM)
    notes = " ".join(got.notes)
    assert "one random goal still on the board, D" in notes and "'GOAL B'" in notes
    got = read_reference(CASES["cut off"][0], REMAINING, 1)
    assert got.goals == [1] and "not read: JSONDecodeError" in " ".join(got.notes)


def test_the_explanation_is_kept_where_the_reference_kept_it() -> None:
    """A parsed answer keeps its explanation even when no letter survives; an unreadable one has none."""
    got = read_reference(fenced(answer(["C"])), REMAINING, RANDOM)
    assert got.status == "fallback" and got.explanation == "the team finishes first"
    items, explanation, reasoning, error = reference_fields("no json here")
    assert (items, explanation, reasoning) == ([], "", "") and error is not None


def test_truncated_answers_are_read_the_same_way() -> None:
    got = read_reference(CASES["partial list"][0], REMAINING, RANDOM, truncated=True)
    assert got.goals == [3] and got.status == "truncated"
    assert any("read as partial" in n for n in got.notes)


def test_read_answer_dispatches_and_lenient_is_unchanged() -> None:
    text = CASES["curly letters"][0]
    lenient = read_answer("lenient", text, REMAINING, 4, [3, 0, 1], random_goal=RANDOM)
    assert letters(lenient.goals) == "BAD" and lenient.status == "repaired"  # repaired and completed
    assert read_answer("reference", text, REMAINING, 4, [3, 0, 1], random_goal=1).goals == [1]
    assert set(ANSWER_MODES) == {"reference", "reference-ollama", "lenient"}
    with pytest.raises(ValueError, match="unknown answers mode"):
        read_answer("strict", text, REMAINING, 4, [3, 0, 1], random_goal=RANDOM)


def test_no_text_raises() -> None:
    for text in ["{" * 100_000, "```json\n" * 20_000, "\x00\xff" * 1000, '{"ranking": ' * 5000, None]:
        got = read_reference(text, REMAINING, RANDOM)
        assert got.status == "fallback" and got.goals == [RANDOM]


def test_no_goal_on_the_board_is_no_goal() -> None:
    """An agent that knows no goal (under a view radius) gets an empty ranking, never an error."""
    got = read_answer("reference", CASES["clean, fenced"][0], [], 4, [], random_goal=None)
    assert got.goals == [] and got.status == "fallback" and "no goal on the board" in got.notes[-1]
