"""LLM-related commands: render (the labeled grid image LLM agents see)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import click


@click.command()
@click.argument("file", type=click.Path(dir_okay=False))
@click.option("--out", type=click.Path(dir_okay=False), required=True, help="PNG file to write.")
@click.option("--size", "size_px", type=click.IntRange(64, 8192), default=480, show_default=True,
              help="Image side in pixels.")
def render(file: str, out: str, size_px: int) -> None:
    """Draw scenario FILE as the paper's labeled grid (PNG).

    Obstacles black with "O", goals red with letters, agents blue with
    numbers, grey cell indices r*N+c+1 counting from the bottom-left, borders
    top green / bottom orange / left yellow / right blue, and a black diagonal
    bar between obstacles that touch only at a corner. The same scenario gives
    the same bytes.
    """
    from ..fileio import check_output
    from ..render import render_state, write_png
    from ..world import load_scenario

    check_output(out, what="--out")
    sc = load_scenario(file)
    png = render_state(sc, size_px=size_px)
    write_png(out, png)
    click.echo(f"wrote {out} ({size_px}x{size_px}, {sc.size}x{sc.size} grid, {sc.k} agents)", err=True)


def print_dry_run(name: str, result: Any, records_dir: Path | None, as_json: bool) -> None:
    """Print the prompts the agents got at t=0 (first round) of a dry-run episode."""
    for rec in (call.to_record() for call in result.calls):
        if rec.get("step") != 0 or rec.get("round") != 1:
            continue
        content = rec["messages"][0]["content"]
        parts = content if isinstance(content, list) else [{"type": "text", "text": content}]
        text = "".join(p["text"] for p in parts if p.get("type") == "text")
        images = [p["path"] for p in parts if p.get("type") == "image"]
        image = str(Path(records_dir) / images[0]) if images and records_dir is not None else None
        if as_json:
            click.echo(json.dumps({"file": name, "agent": rec["agent"], "step": 0, "template": rec["template"],
                                   "template_sha": rec["template_sha"], "prompt": text, "image": image}))
        else:
            head = f"===== {name}: agent {rec['agent']}, t=0 (template {rec['template']} {rec['template_sha']})"
            click.echo(head + (f", image {image}" if image else "") + " =====")
            click.echo(text)


COMMANDS = [render]
