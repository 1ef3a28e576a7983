"""Server-side pieces of the participant pages: the consent text's Markdown, the ringed agent
image, and the small pages of the join link (study full, bad link).

:func:`markdown_html` renders the subset of Markdown a consent form needs (headings,
paragraphs, bulleted and numbered lists, ``**bold**``, ``*italic*``, ``[links](https://...)``).
Every character of the source is HTML-escaped first, so no markup or script in the
file reaches the page; links may only be ``http``, ``https`` or ``mailto``.
"""

from __future__ import annotations

import html
import io
import re
import threading

from ..world import Scenario

_lock = threading.Lock()
#: The ring around the participant's own agent (a colour the paper-style image uses nowhere else).
RING_COLOUR = "#e0119d"
_LINK = re.compile(r"\[([^\]]+)\]\(((?:https?://|mailto:)[^\s()<>\"']+)\)")
_BOLD = re.compile(r"\*\*(.+?)\*\*")
_EM = re.compile(r"(?<![\w*])[*_](?![\s*_])(.+?)(?<![\s*_])[*_](?![\w*])")
_ITEM = re.compile(r"^\s*(?:[-*+]|(\d+)[.)])\s+(.*)$")


def _inline(text: str) -> str:
    """Escaped text with bold, italic and links."""
    out = html.escape(text, quote=True)
    out = _LINK.sub(lambda m: f'<a href="{m.group(2)}" rel="noopener noreferrer">{m.group(1)}</a>', out)
    out = _BOLD.sub(r"<strong>\1</strong>", out)
    return _EM.sub(r"<em>\1</em>", out)


def markdown_html(text: str) -> str:
    """HTML of the Markdown subset described in the module docstring (always safe to embed)."""
    blocks: list[str] = []
    para: list[str] = []
    items: list[str] = []
    kind = ""

    def flush() -> None:
        nonlocal kind
        if para:
            blocks.append(f"<p>{_inline(' '.join(para))}</p>")
            para.clear()
        if items:
            blocks.append(f"<{kind}>" + "".join(f"<li>{_inline(i)}</li>" for i in items) + f"</{kind}>")
            items.clear()

    for line in text.splitlines():
        heading = re.match(r"^(#{1,4})\s+(.*)$", line)
        item = _ITEM.match(line)
        if not line.strip():
            flush()
        elif heading:
            flush()
            level = min(len(heading.group(1)) + 1, 5)
            blocks.append(f"<h{level}>{_inline(heading.group(2).strip())}</h{level}>")
        elif item:
            if para or (items and kind != ("ol" if item.group(1) else "ul")):
                flush()
            kind = "ol" if item.group(1) else "ul"
            items.append(item.group(2))
        elif items and line.startswith((" ", "\t")):
            items[-1] += " " + line.strip()
        else:
            if items:
                flush()
            para.append(line.strip())
    flush()
    return "\n".join(blocks)


def ringed_png(scenario: Scenario, agent: int) -> bytes:
    """The paper-style image of ``scenario`` with a pink ring (:data:`RING_COLOUR`) around agent ``agent`` (1-based):
    the participant's own agent in agent mode."""
    import matplotlib as mpl
    import matplotlib.style
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle

    from ..render import DPI, SIZE_PX, draw_state

    r, c = (int(x) for x in scenario.agents[agent - 1])
    with _lock, mpl.rc_context():
        matplotlib.style.use("default")
        fig = Figure(figsize=(SIZE_PX / DPI, SIZE_PX / DPI), dpi=DPI, facecolor="white")
        FigureCanvasAgg(fig)
        ax = fig.add_axes((0.0, 0.0, 1.0, 1.0))
        draw_state(ax, scenario)
        width = min(4.0, max(1.5, 60 / scenario.size))  # points: about a sixth of a cell, 1.5 to 4
        ax.add_patch(Circle((c + 0.5, r + 0.5), 0.62, facecolor="none", edgecolor=RING_COLOUR,
                            linewidth=width, zorder=8))
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=DPI, facecolor="white", metadata={"Software": None})
    return buf.getvalue()


def message_page(title: str, text: str, *, code: str | None = None, redirect: str | None = None) -> str:
    """A small self-contained page (study full, bad link): a title, a line, an optional code and link."""
    e = html.escape
    extra = f'<p>Your code: <strong id="code">{e(code)}</strong></p>' if code else ""
    if redirect:
        extra += f'<p><a id="redirect" href="{e(redirect)}">Return to the study platform</a></p>'
    return (f'<!DOCTYPE html><html lang="en"><head><meta charset="utf-8">'
            f'<meta name="viewport" content="width=device-width, initial-scale=1">'
            f'<meta name="referrer" content="no-referrer"><title>{e(title)}</title>'
            f'<link rel="stylesheet" href="/static/study.css"></head><body><main>'
            f'<h1>{e(title)}</h1><p id="message-text">{e(text)}</p>{extra}</main></body></html>')
