"""Oracle models: OpenAI-compatible servers on 127.0.0.1 whose answers have a known exact result.

An oracle reads the prompt exactly as a careful model would: it finds the
distance table in the prompt's text (the line that starts with ``agent |``, not
the indented worked example), its own row (``(you)``, or the row of "You are
agent N") and the free goals (the
columns not marked ``*``), and answers

* ``greedy``: the free goals by its own distance, ties by letter, unreachable
  last. An LLM row driven by it must equal the Greedy row world by world.
* ``optimal``: the goal the min-max (bottleneck) assignment of the table gives it
  first, then the rest by distance. It must equal "Optimal, simulated".

With ``response_format`` absent the answer is free text with the JSON in a
fenced block (the paper's form), else a bare JSON object. Nothing in the answer
comes from outside the prompt, so an equality proves that the prompt's numbers
are right and that the pipeline adds nothing.
"""

from __future__ import annotations

import json
import re
from http.server import BaseHTTPRequestHandler
from typing import Any

import numpy as np

from fakeopenai import ScriptedServer, completion, send
from goalassign.solvers import optimal

_HEAD = re.compile(r"^agent\s*\|(.*)$", re.M)


def read_table(text: str) -> tuple[int, list[str], list[int], dict[int, list[int]]]:
    """(my agent number, free letters, my distances to them, active agent -> distances) from a prompt."""
    m = _HEAD.search(text)
    if m is None:
        raise ValueError("no distance table in the prompt")
    cols = [c.strip() for c in m.group(1).split("|")]
    lines = text[m.end():].lstrip("\n").splitlines()[1:]  # skip the ---+--- rule
    rows: dict[int, list[str]] = {}
    me = None
    for line in lines:
        if "|" not in line:
            break
        label, *cells = [c.strip() for c in line.split("|")]
        agent = int(label.split()[0])
        if "(you)" in label:
            me = agent
        rows[agent] = cells
    if me is None:  # a table without the (you) mark (template compact): the prompt says who we are
        who = re.search(r"You are agent (\d+)", text)
        if who is None:
            raise ValueError("no (you) row in the distance table and no 'You are agent N'")
        me = int(who.group(1))
    free = [i for i, c in enumerate(cols) if not c.endswith("*")]
    letters = [cols[i] for i in free]

    def value(cell: str) -> int:
        return -1 if cell == "-" else int(cell)

    active = {a: [value(cells[i]) for i in free] for a, cells in rows.items() if "\u221e" not in cells}
    return me, letters, active[me], active


def greedy_order(letters: list[str], dist: list[int]) -> list[str]:
    far = 1 << 30
    return [lab for _, lab in sorted((far if d < 0 else d, lab) for d, lab in zip(dist, letters, strict=True))]


def oracle_ranking(kind: str, text: str) -> list[str]:
    me, letters, mine, active = read_table(text)
    order = greedy_order(letters, mine)
    if kind == "greedy":
        return order
    agents = sorted(active)
    matrix = np.array([active[a] for a in agents], dtype=np.int64)
    col = int(optimal(matrix).goal_of[agents.index(me)])
    if col < 0:
        return order
    return [letters[col], *(lab for lab in order if lab != letters[col])]


class OracleServer(ScriptedServer):
    """/v1/chat/completions answered by :func:`oracle_ranking` (``kind`` greedy or optimal)."""

    def __init__(self, kind: str) -> None:
        self.kind = kind
        self.count = 0
        self.last: dict[str, Any] = {}
        super().__init__()

    def answer(self, handler: BaseHTTPRequestHandler, body: dict[str, Any], text: str) -> None:
        ranking = oracle_ranking(self.kind, text)
        answer = json.dumps({"reasoning": f"{self.kind} from the table", "explanation": "read off",
                             "ranking": ranking})
        if not body.get("response_format"):
            answer = f"Reading the table, step by step.\n```json\n{answer}\n```\nDone."
        with self.lock:
            self.count += 1
            self.last = body
        send(handler, 200, completion(answer, body.get("model"), 50, 20))
