"""The study web application (Starlette; ``goalassign study serve`` runs it under uvicorn).

Pages
    ``GET /p/{token}``          the participant's page (static HTML + JS from ``static/``)
    ``GET /admin/{admin}``      progress per participant and world
JSON API (what the page itself uses)
    ``GET  /api/{token}/task``    the current task, or ``{"done": true}``
    ``POST /api/{token}/answer``  ``{"task": ID, "assignment": {...}}`` or ``{"task": ID, "ranking": [...]}``
    ``GET  /api/{token}/image/{task}``  the task's paper-style PNG
    ``GET  /api/admin/{admin}/progress``  the admin page's numbers

Status codes: 200 stored; 400 ``{"error": ...}`` for an invalid body or a task that
is not the current one; 404 for an unknown token (or another participant's task);
409 when the task was already answered; 413 for a body over :data:`MAX_BODY` bytes.
Every field is validated here, whatever the page already checked.
"""

from __future__ import annotations

import contextlib
import html
import json
from collections.abc import AsyncIterator
from importlib import resources
from pathlib import Path
from typing import Any

from ..distance import Distances
from .answers import AnswerError, parse_answer, task_view
from .store import StudyStore

#: Largest request body accepted, in bytes (a 26-agent assignment is under 400).
MAX_BODY = 8192

SECURITY_HEADERS = {
    "Cache-Control": "no-store",
    "X-Content-Type-Options": "nosniff",
    "Referrer-Policy": "no-referrer",
    "X-Frame-Options": "DENY",
}
PAGE_CSP = "default-src 'self'; img-src 'self'; style-src 'self'; script-src 'self'; frame-ancestors 'none'"
STATIC_FILES = {"study.js": "text/javascript; charset=utf-8", "study.css": "text/css; charset=utf-8"}


def _static(name: str) -> bytes:
    return resources.files("goalassign.study").joinpath("static", name).read_bytes()


class StudyApp:
    """The state behind the routes: the store, the study file, worlds and their distances."""

    def __init__(self, folder: str | Path) -> None:
        self.folder = Path(folder)
        self.store = StudyStore(self.folder)
        self.cfg = self.store.config()
        self.admin_token = self.store.meta("admin_token") or ""
        self.worlds = self.store.worlds(practice=True)
        self.distances = {w: Distances(sc) for w, sc in self.worlds.items()}
        self.page = _static("participant.html")
        self.static = {name: _static(name) for name in STATIC_FILES}

    def close(self) -> None:
        self.store.close()


def build_app(folder: str | Path) -> Any:
    """The Starlette application serving the study in ``folder``."""
    from starlette.applications import Starlette
    from starlette.requests import ClientDisconnect, Request
    from starlette.responses import JSONResponse, PlainTextResponse, Response
    from starlette.routing import Route

    state = StudyApp(folder)

    def js(data: Any, status: int = 200) -> Response:
        return JSONResponse(data, status_code=status, headers=SECURITY_HEADERS)

    def err(status: int, message: str) -> Response:
        return js({"error": message}, status)

    def person(request: Request) -> dict[str, Any] | None:
        return state.store.participant_by_token(str(request.path_params["token"]))

    async def index(request: Request) -> Response:
        return PlainTextResponse("goalassign study server: open the link you were given.\n",
                                 headers=SECURITY_HEADERS)

    async def page(request: Request) -> Response:
        if person(request) is None:
            return PlainTextResponse("unknown link\n", status_code=404, headers=SECURITY_HEADERS)
        return Response(state.page, media_type="text/html; charset=utf-8",
                        headers={**SECURITY_HEADERS, "Content-Security-Policy": PAGE_CSP})

    async def static(request: Request) -> Response:
        name = str(request.path_params["name"])
        if name not in STATIC_FILES:
            return PlainTextResponse("not found\n", status_code=404)
        return Response(state.static[name], media_type=STATIC_FILES[name], headers=SECURITY_HEADERS)

    async def task(request: Request) -> Response:
        p = person(request)
        if p is None:
            return err(404, "unknown token")
        answered, total = state.store.counts(p["id"])
        # ?peek=1 (the instruction screen) does not start the task's clock
        t = state.store.current_task(p["id"], show=request.query_params.get("peek") != "1")
        if t is None:
            return js({"done": True, "title": state.cfg.title, "progress": {"done": answered, "total": total}})
        sc = state.worlds[t.world]
        cond = state.cfg.condition(p["condition"])
        declared = (state.store.declared(t.team, t.world, exclude_agent=t.agent)
                    if state.cfg.mode == "agent" and cond.others == "declared" else None)
        view = task_view(t, sc, state.distances[t.world], cond, mode=state.cfg.mode,
                         image_url=f"/api/{request.path_params['token']}/image/{t.id}", declared=declared)
        view["title"] = state.cfg.title
        view["progress"] = {"done": answered, "total": total}
        return js(view)

    async def image(request: Request) -> Response:
        p = person(request)
        try:
            tid = int(str(request.path_params["task"]))
        except ValueError:
            tid = -1
        t = state.store.task(tid) if p is not None and 0 <= tid < 2**62 else None
        if p is None or t is None or t.participant != p["id"]:
            return err(404, "unknown token or task")
        data = (state.folder / "images" / f"{t.world}.png").read_bytes()
        return Response(data, media_type="image/png", headers=SECURITY_HEADERS)

    async def answer(request: Request) -> Response:
        p = person(request)
        if p is None:
            return err(404, "unknown token")
        length = request.headers.get("content-length")
        if length is not None and not length.isdigit():
            return err(400, "bad Content-Length")
        if length is not None and int(length) > MAX_BODY:
            return err(413, f"request body over {MAX_BODY} bytes")
        chunks: list[bytes] = []
        size = 0
        try:
            async for chunk in request.stream():
                size += len(chunk)
                if size > MAX_BODY:
                    return err(413, f"request body over {MAX_BODY} bytes")
                chunks.append(chunk)
        except ClientDisconnect:
            return err(400, "request body incomplete")
        try:
            body = json.loads(b"".join(chunks).decode("utf-8"))
        except (UnicodeDecodeError, ValueError, RecursionError):
            return err(400, "the body must be JSON")
        if isinstance(body, dict) and type(body.get("task")) is int:
            t = state.store.task(body["task"]) if 0 <= body["task"] < 2**62 else None
        else:
            t = None
        current = state.store.current_task(p["id"], show=False)
        if t is None or t.participant != p["id"]:
            t = current  # validate the fields against the current task; a wrong id is refused below
            if t is None:
                return err(409, "every task is already answered")
        elif t.answer is not None:
            return err(409, f"task {t.id} is already answered")
        try:
            stored = parse_answer(body, t, state.worlds[t.world], mode=state.cfg.mode)
        except AnswerError as exc:
            return err(400, str(exc))
        if current is None or body["task"] != current.id:
            return err(400, f"wrong task: the current task is {current.id if current else 'none'}")
        if not state.store.store_answer(current.id, stored):
            return err(409, f"task {current.id} is already answered")
        answered, total = state.store.counts(p["id"])
        return js({"ok": True, "task": current.id, "progress": {"done": answered, "total": total}})

    def admin_ok(request: Request) -> bool:
        import secrets

        return bool(state.admin_token) and secrets.compare_digest(
            str(request.path_params["admin"]).encode(), state.admin_token.encode())

    def progress() -> dict[str, Any]:
        people = []
        tasks = state.store.tasks(scored_only=True)
        for p in state.store.participants():
            mine = [t for t in tasks if t.participant == p["id"]]
            worlds: dict[str, list[int]] = {}
            for t in mine:
                worlds.setdefault(t.world, [0, 0])
                worlds[t.world][1] += 1
                worlds[t.world][0] += t.answer is not None
            people.append({"participant": p["id"], "condition": p["condition"], "team": p["team"],
                           "source": p["source"], "answered": sum(t.answer is not None for t in mine),
                           "tasks": len(mine), "worlds": {w: {"answered": a, "tasks": n}
                                                          for w, (a, n) in worlds.items()}})
        return {"title": state.cfg.title, "mode": state.cfg.mode, "participants": people}

    async def admin_json(request: Request) -> Response:
        if not admin_ok(request):
            return err(404, "unknown admin token")
        return js(progress())

    async def admin(request: Request) -> Response:
        if not admin_ok(request):
            return PlainTextResponse("unknown link\n", status_code=404, headers=SECURITY_HEADERS)
        data = progress()
        e = html.escape
        wids = list(state.store.world_dicts())
        head = "".join(f"<th>{e(w)}</th>" for w in wids)
        rows = []
        for p in data["participants"]:
            cells = []
            for w in wids:
                c = p["worlds"].get(w)
                cells.append("<td>-</td>" if c is None else
                             f'<td class="{"done" if c["answered"] == c["tasks"] else "open"}">'
                             f'{c["answered"]}/{c["tasks"]}</td>')
            rows.append(f"<tr><th>{e(p['participant'])}</th><td>{e(p['condition'])}</td><td>{e(p['team'])}</td>"
                        f"<td>{p['answered']}/{p['tasks']}</td>{''.join(cells)}</tr>")
        done = sum(p["answered"] for p in data["participants"])
        total = sum(p["tasks"] for p in data["participants"])
        body = f"""<!DOCTYPE html><html lang="en"><head><meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>{e(state.cfg.title)}: progress</title><link rel="stylesheet" href="/static/study.css"></head>
<body class="admin"><main><h1>{e(state.cfg.title)}: progress</h1>
<p>Mode {e(state.cfg.mode)}; {len(data['participants'])} participants; {done} of {total} scored tasks answered.
Reload to refresh.</p>
<div class="scroll"><table id="progress"><thead><tr><th>participant</th><th>condition</th><th>team</th>
<th>answered</th>{head}</tr></thead><tbody>{''.join(rows)}</tbody></table></div></main></body></html>"""
        return Response(body, media_type="text/html; charset=utf-8",
                        headers={**SECURITY_HEADERS, "Content-Security-Policy": PAGE_CSP})

    routes = [
        Route("/", index),
        Route("/p/{token}", page),
        Route("/static/{name}", static),
        Route("/api/admin/{admin}/progress", admin_json),
        Route("/admin/{admin}", admin),
        Route("/api/{token}/task", task),
        Route("/api/{token}/answer", answer, methods=["POST"]),
        Route("/api/{token}/image/{task}", image),
    ]

    async def not_found(request: Request, exc: Exception) -> Response:
        return err(404, "not found")

    async def not_allowed(request: Request, exc: Exception) -> Response:
        return err(405, "method not allowed")

    @contextlib.asynccontextmanager
    async def lifespan(app: Any) -> AsyncIterator[None]:
        try:
            yield
        finally:
            state.close()

    app = Starlette(routes=routes, exception_handlers={404: not_found, 405: not_allowed}, lifespan=lifespan)
    app.state.study = state
    return app
