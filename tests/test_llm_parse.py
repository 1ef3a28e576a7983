"""Answer parsing, the answer cache and the price table (no model needed)."""

from __future__ import annotations

import multiprocessing
import threading
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from goalassign.errors import InputError
from goalassign.llm.cache import Cache, cache_key
from goalassign.llm.parse import normalise_label, parse_answer
from goalassign.llm.pricing import cost_usd, load_prices, price_of

REMAINING = [0, 1, 2]  # A, B, C unclaimed; D claimed (4 goals in the world)
BY_DISTANCE = [2, 0, 1]  # C, A, B


def parse(text: str | None):
    return parse_answer(text, REMAINING, 4, BY_DISTANCE)


@pytest.mark.parametrize("text", [
    '{"reasoning": "r", "explanation": "e", "ranking": ["B", "A", "C"]}',
    '```json\n{"reasoning": "r", "explanation": "e", "ranking": ["B", "A", "C"]}\n```',
    'Sure! Here it is: {"reasoning": "r", "explanation": "e", "ranking": ["B", "A", "C"]} Hope that helps.',
    '{"reasoning": "r", "explanation": "e", "ranking": ["goal b", "a)", "(C)"]}',
    '{"Reasoning": "r", "Explanation": "e", "Ranking": "B > A > C"}',
])
def test_clean_answers(text: str) -> None:
    r = parse(text)
    assert r.goals == [1, 0, 2] and r.status == "ok"
    assert r.reasoning == "r" and r.explanation == "e"


def test_partial_and_bad_entries_are_repaired() -> None:
    r = parse('{"ranking": ["B", "D", "Q", "B", "x y"]}')
    assert r.goals == [1, 2, 0] and r.status == "repaired"  # B, then C, A by distance
    notes = " ".join(r.notes)
    assert "D (claimed)" in notes and "Q (unknown)" in notes and "B (duplicate)" in notes


def test_truncated_json_is_salvaged() -> None:
    r = parse('{"reasoning": "long and cut', )
    assert r.status == "fallback"
    r = parse('{"ranking": ["A", "C"], "reasoning": "cut off here')
    assert r.goals == [0, 2, 1] and r.status == "repaired"


def test_curly_quotes() -> None:
    r = parse("{\u201cranking\u201d: [\u201cC\u201d, \u201cB\u201d, \u201cA\u201d]}")
    assert r.goals == [2, 1, 0] and r.status == "repaired"


@pytest.mark.parametrize("text", [None, "", "I like goal A.", "{}", '{"ranking": []}', '{"ranking": 3}', "[1, 2]"])
def test_nothing_usable_falls_back(text: str | None) -> None:
    r = parse(text)
    assert r.goals == BY_DISTANCE and r.status == "fallback"


def test_normalise_label() -> None:
    assert normalise_label("goal b") == "B"
    assert normalise_label(" B) ") == "B"
    assert normalise_label("Goal: aa") == "AA"
    assert normalise_label({"goal": "c"}) == "C"
    assert normalise_label(3) is None
    assert normalise_label("  ") is None


# ------------------------------------------------------------------ cache


def test_cache_key_and_roundtrip(tmp_path: Path) -> None:
    ident = {"backend": "openai", "base_url": "http://x/v1", "model": "m"}
    msgs = [{"role": "user", "content": "hi"}]
    k1 = cache_key(ident, {"temperature": 0}, msgs)
    assert k1 == cache_key(dict(reversed(list(ident.items()))), {"temperature": 0}, msgs)
    assert k1 != cache_key(ident, {"temperature": 0.5}, msgs)
    assert k1 != cache_key(ident, {"temperature": 0}, [{"role": "user", "content": "hi!"}])
    assert k1 != cache_key({**ident, "model": "m2"}, {"temperature": 0}, msgs)
    c = Cache(tmp_path / "c.sqlite")
    assert c.get(k1) is None
    c.put(k1, {"text": "x", "prompt_tokens": 3})
    assert Cache(tmp_path / "c.sqlite").get(k1) == {"text": "x", "prompt_tokens": 3}


def _writer(path: str, start: int) -> None:
    c = Cache(path)
    for i in range(start, start + 100):
        c.put(f"k{i}", {"i": i})
        assert c.get(f"k{i}") == {"i": i}


def test_cache_threads_and_processes(tmp_path: Path) -> None:
    path = str(tmp_path / "shared.sqlite")
    Cache(path)
    ctx = multiprocessing.get_context("spawn")
    procs = [ctx.Process(target=_writer, args=(path, 1000 * (j + 1))) for j in range(2)]
    for p in procs:
        p.start()
    threads = [threading.Thread(target=_writer, args=(path, 10_000 * (j + 1))) for j in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for p in procs:
        p.join(60)
        assert p.exitcode == 0
    assert len(Cache(path)) == 500


def test_default_cache_path(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    from goalassign.llm.cache import default_cache_path

    monkeypatch.setenv("GOALASSIGN_CACHE", str(tmp_path / "x.sqlite"))
    assert default_cache_path() == tmp_path / "x.sqlite"
    monkeypatch.delenv("GOALASSIGN_CACHE")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert default_cache_path() == tmp_path / "goalassign" / "llm-cache.sqlite"


# ------------------------------------------------------------------ prices


def test_prices(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("GOALASSIGN_PRICES", raising=False)
    table = load_prices()
    assert price_of("gpt-4.1", "openai", "https://api.openai.com/v1", table) == (2.0, 8.0)
    assert price_of("gpt-4.1-mini-2025-04-14", "openai", None, table) == (0.4, 1.6)
    assert price_of("anything", "llama-cpp") == (0.0, 0.0)
    assert price_of("gpt-4.1", "openai", "http://127.0.0.1:8080/v1", table) == (0.0, 0.0)
    assert price_of("mystery", "openai", "https://example.com/v1", table) is None
    assert cost_usd(1_000_000, 500_000, (2.0, 8.0)) == pytest.approx(6.0)
    assert cost_usd(10, 10, None) is None
    f = tmp_path / "prices.yaml"
    f.write_text("mystery: {input: 1.5, output: 3}\ngpt-4.1: [1, 2]\n")
    monkeypatch.setenv("GOALASSIGN_PRICES", str(f))
    table = load_prices()
    assert table["mystery"] == (1.5, 3.0) and table["gpt-4.1"] == (1.0, 2.0)
    f.write_text("mystery: cheap\n")
    with pytest.raises(InputError, match="mystery"):
        load_prices()


# --- any text is safe: never an exception, always one of the statuses


@pytest.mark.parametrize("text", [
    "[" * 5000, "{" * 5000, '{"a":' * 5000, "]" * 5000 + "[" * 5000, '{"ranking": ' + "[" * 5000,
    "word " * 200_000, "{" + " x" * 500_000, "\x00\xff" * 1000, '{"ranking": ["A", ' * 3000,
    '{"ranking": [' + '{"goal": ' * 3000 + '"A"' + "}" * 3000 + "]}",
])
def test_hostile_answers_give_a_status(text: str) -> None:
    r = parse(text)
    assert r.status in ("ok", "repaired", "fallback", "truncated")
    assert sorted(r.goals) == REMAINING


def test_a_later_object_with_a_ranking_is_not_hidden() -> None:
    r = parse('First {"1": "B"} as a note, then {"reasoning": "r", "explanation": "e", "ranking": ["B", "C", "A"]}')
    assert r.goals == [1, 2, 0] and r.status == "ok"
    fenced = 'Plan: {"agent": 1}\n```json\n{"note": 1}\n```\n```json\n{"ranking": ["A", "B", "C"]}\n```'
    assert parse(fenced).goals == [0, 1, 2]


def test_truncated_flag_and_random_bad_answer() -> None:
    r = parse_answer('{"ranking": ["B"', REMAINING, 4, BY_DISTANCE, truncated=True)
    assert r.status == "truncated" and r.goals[0] == 1
    r = parse_answer("nothing here", REMAINING, 4, BY_DISTANCE, bad_answer=[0])
    assert r.status == "fallback" and r.goals == [0]


@settings(max_examples=300, deadline=None)
@given(st.text(max_size=400) | st.text(alphabet='{}[]":,ABCrankig \n`', max_size=400))
def test_fuzz_never_raises(text: str) -> None:
    r = parse(text)
    assert r.status in ("ok", "repaired", "fallback", "truncated")
    assert len(set(r.goals)) == len(r.goals) and set(r.goals) <= set(REMAINING)


def test_a_file_that_is_not_an_answer_cache_is_refused_untouched(tmp_path: Path) -> None:
    import sqlite3

    garbage = tmp_path / "garbage.sqlite"
    garbage.write_bytes(b"\x00not sqlite\xff" * 400)
    with pytest.raises(InputError, match="garbage.sqlite: cannot use this file as the LLM answer cache"):
        Cache(garbage)
    foreign = tmp_path / "foreign.sqlite"
    con = sqlite3.connect(foreign)
    con.execute("CREATE TABLE people (name TEXT)")
    con.commit()
    con.close()
    before = foreign.read_bytes()
    with pytest.raises(InputError, match="another database"):
        Cache(foreign)
    assert foreign.read_bytes() == before
    with pytest.raises(InputError, match="cache"):
        Cache(tmp_path)  # a folder
