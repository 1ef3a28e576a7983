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
from typing import TYPE_CHECKING, Any

from ..distance import Distances
from .answers import AnswerError, parse_answer, task_view
from .store import StudyStore

if TYPE_CHECKING:  # starlette is imported by the routes, not when the CLI starts
    from starlette.requests import Request
    from starlette.responses import Response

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
    """The state behind the routes: the store, the study file, worlds and their distances.

    Built once by :func:`build_app` and kept as ``app.state.study``; every route reads it
    from there (:func:`_study`).
    """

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
    """The Starlette application serving the study in ``folder``: its routes and its state."""
    from starlette.applications import Starlette
    from starlette.routing import Route

    routes = [
        Route("/", index),
        Route("/p/{token}", participant_page),
        Route("/static/{name}", static_file),
        Route("/api/admin/{admin}/progress", admin_progress),
        Route("/admin/{admin}", admin_page),
        Route("/api/{token}/task", current_task),
        Route("/api/{token}/answer", post_answer, methods=["POST"]),
        Route("/api/{token}/image/{task}", task_image),
    ]
    state = StudyApp(folder)
    app = Starlette(routes=routes, exception_handlers={404: not_found, 405: method_not_allowed}, lifespan=lifespan)
    app.state.study = state
    return app


@contextlib.asynccontextmanager
async def lifespan(app: Any) -> AsyncIterator[None]:
    """Serve, then close the study's store when the server stops."""
    try:
        yield
    finally:
        app.state.study.close()


# --- helpers of the routes ----------------------------------------------------------------------


def _study(request: Request) -> StudyApp:
    """The study the request's application serves."""
    study: StudyApp = request.app.state.study
    return study


def _json(data: Any, status: int = 200) -> Response:
    """A JSON response with the security headers."""
    from starlette.responses import JSONResponse

    return JSONResponse(data, status_code=status, headers=SECURITY_HEADERS)


def _error(status: int, message: str) -> Response:
    """``{"error": message}`` with ``status``."""
    return _json({"error": message}, status)


def _unknown_link() -> Response:
    """The plain-text 404 of a page whose link is not a participant's (or the admin's)."""
    from starlette.responses import PlainTextResponse

    return PlainTextResponse("unknown link\n", status_code=404, headers=SECURITY_HEADERS)


def _html(body: str | bytes) -> Response:
    """An HTML page with the security headers and the page's Content-Security-Policy."""
    from starlette.responses import Response

    return Response(body, media_type="text/html; charset=utf-8",
                    headers={**SECURITY_HEADERS, "Content-Security-Policy": PAGE_CSP})


def _person(request: Request) -> dict[str, Any] | None:
    """The participant whose token is in the path, or None."""
    return _study(request).store.participant_by_token(str(request.path_params["token"]))


def _progress_of(study: StudyApp, participant: str) -> dict[str, int]:
    """``{"done", "total"}``: the participant's answered and total tasks."""
    answered, total = study.store.counts(participant)
    return {"done": answered, "total": total}


def _admin_ok(request: Request) -> bool:
    """The path's admin token is the study's (compared in constant time)."""
    import secrets

    study = _study(request)
    return bool(study.admin_token) and secrets.compare_digest(
        str(request.path_params["admin"]).encode(), study.admin_token.encode())


# --- participant routes -------------------------------------------------------------------------


async def index(request: Request) -> Response:
    """``GET /``: a line telling a visitor to open their link."""
    from starlette.responses import PlainTextResponse

    return PlainTextResponse("goalassign study server: open the link you were given.\n",
                             headers=SECURITY_HEADERS)


async def participant_page(request: Request) -> Response:
    """``GET /p/{token}``: the participant's page (the same static HTML for everyone)."""
    if _person(request) is None:
        return _unknown_link()
    return _html(_study(request).page)


async def static_file(request: Request) -> Response:
    """``GET /static/{name}``: the page's script and style sheet."""
    from starlette.responses import PlainTextResponse, Response

    name = str(request.path_params["name"])
    if name not in STATIC_FILES:
        return PlainTextResponse("not found\n", status_code=404)
    return Response(_study(request).static[name], media_type=STATIC_FILES[name], headers=SECURITY_HEADERS)


async def current_task(request: Request) -> Response:
    """``GET /api/{token}/task``: the participant's current task, or ``{"done": true}``."""
    study = _study(request)
    p = _person(request)
    if p is None:
        return _error(404, "unknown token")
    progress = _progress_of(study, p["id"])
    # ?peek=1 (the instruction screen) does not start the task's clock
    t = study.store.current_task(p["id"], show=request.query_params.get("peek") != "1")
    if t is None:
        return _json({"done": True, "title": study.cfg.title, "progress": progress})
    cond = study.cfg.condition(p["condition"])
    declared = (study.store.declared(t.team, t.world, exclude_agent=t.agent)
                if study.cfg.mode == "agent" and cond.others == "declared" else None)
    view = task_view(t, study.worlds[t.world], study.distances[t.world], cond, mode=study.cfg.mode,
                     image_url=f"/api/{request.path_params['token']}/image/{t.id}", declared=declared)
    view["title"] = study.cfg.title
    view["progress"] = progress
    return _json(view)


async def task_image(request: Request) -> Response:
    """``GET /api/{token}/image/{task}``: the task's PNG, for the participant's own tasks only."""
    from starlette.responses import Response

    study = _study(request)
    p = _person(request)
    try:
        tid = int(str(request.path_params["task"]))
    except ValueError:
        tid = -1
    t = study.store.task(tid) if p is not None and 0 <= tid < 2**62 else None
    if p is None or t is None or t.participant != p["id"]:
        return _error(404, "unknown token or task")
    data = (study.folder / "images" / f"{t.world}.png").read_bytes()
    return Response(data, media_type="image/png", headers=SECURITY_HEADERS)


async def _read_body(request: Request) -> bytes | Response:
    """The request body, or the error response: 400 for a bad Content-Length or an incomplete
    body, 413 over :data:`MAX_BODY` bytes (checked while reading, so a chunked upload counts too)."""
    from starlette.requests import ClientDisconnect

    length = request.headers.get("content-length")
    if length is not None and not length.isdigit():
        return _error(400, "bad Content-Length")
    if length is not None and int(length) > MAX_BODY:
        return _error(413, f"request body over {MAX_BODY} bytes")
    chunks: list[bytes] = []
    size = 0
    try:
        async for chunk in request.stream():
            size += len(chunk)
            if size > MAX_BODY:
                return _error(413, f"request body over {MAX_BODY} bytes")
            chunks.append(chunk)
    except ClientDisconnect:
        return _error(400, "request body incomplete")
    return b"".join(chunks)


async def post_answer(request: Request) -> Response:
    """``POST /api/{token}/answer``: validate the answer to the current task and store it, once.

    The answer is stored by one ``UPDATE ... WHERE answer IS NULL`` in its own SQLite
    transaction (:meth:`StudyStore.store_answer`): a second submission gets 409.
    """
    study = _study(request)
    p = _person(request)
    if p is None:
        return _error(404, "unknown token")
    raw = await _read_body(request)
    if not isinstance(raw, bytes):
        return raw
    try:
        body = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, ValueError, RecursionError):
        return _error(400, "the body must be JSON")
    if isinstance(body, dict) and type(body.get("task")) is int:
        t = study.store.task(body["task"]) if 0 <= body["task"] < 2**62 else None
    else:
        t = None
    current = study.store.current_task(p["id"], show=False)
    if t is None or t.participant != p["id"]:
        t = current  # validate the fields against the current task; a wrong id is refused below
        if t is None:
            return _error(409, "every task is already answered")
    elif t.answer is not None:
        return _error(409, f"task {t.id} is already answered")
    try:
        stored = parse_answer(body, t, study.worlds[t.world], mode=study.cfg.mode)
    except AnswerError as exc:
        return _error(400, str(exc))
    if current is None or body["task"] != current.id:
        return _error(400, f"wrong task: the current task is {current.id if current else 'none'}")
    if not study.store.store_answer(current.id, stored):
        return _error(409, f"task {current.id} is already answered")
    return _json({"ok": True, "task": current.id, "progress": _progress_of(study, p["id"])})


# --- admin routes -------------------------------------------------------------------------------


def progress(study: StudyApp) -> dict[str, Any]:
    """The admin page's numbers: answered and total scored tasks per participant and world."""
    people = []
    tasks = study.store.tasks(scored_only=True)
    for p in study.store.participants():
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
    return {"title": study.cfg.title, "mode": study.cfg.mode, "participants": people}


async def admin_progress(request: Request) -> Response:
    """``GET /api/admin/{admin}/progress``: :func:`progress` as JSON."""
    if not _admin_ok(request):
        return _error(404, "unknown admin token")
    return _json(progress(_study(request)))


async def admin_page(request: Request) -> Response:
    """``GET /admin/{admin}``: the progress table, one row per participant, one column per world."""
    if not _admin_ok(request):
        return _unknown_link()
    return _html(progress_html(_study(request)))


def progress_html(study: StudyApp) -> str:
    """The admin page's HTML (every value escaped)."""
    data = progress(study)
    e = html.escape
    wids = list(study.store.world_dicts())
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
    return f"""<!DOCTYPE html><html lang="en"><head><meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>{e(study.cfg.title)}: progress</title><link rel="stylesheet" href="/static/study.css"></head>
<body class="admin"><main><h1>{e(study.cfg.title)}: progress</h1>
<p>Mode {e(study.cfg.mode)}; {len(data['participants'])} participants; {done} of {total} scored tasks answered.
Reload to refresh.</p>
<div class="scroll"><table id="progress"><thead><tr><th>participant</th><th>condition</th><th>team</th>
<th>answered</th>{head}</tr></thead><tbody>{''.join(rows)}</tbody></table></div></main></body></html>"""


# --- errors -------------------------------------------------------------------------------------


async def not_found(request: Request, exc: Exception) -> Response:
    """Any unrouted path: ``{"error": "not found"}``, 404."""
    return _error(404, "not found")


async def method_not_allowed(request: Request, exc: Exception) -> Response:
    """A route asked with the wrong method: ``{"error": "method not allowed"}``, 405."""
    return _error(405, "method not allowed")
