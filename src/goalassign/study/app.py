"""The study web application (Starlette; ``goalassign study serve`` runs it under uvicorn).

Pages
    ``GET /join/{link}?PROLIFIC_PID=...``  the single study link: assigns a free slot (balanced over
                                conditions; the same platform id always the same slot) and redirects
                                (303) to its ``/p/{token}``; 410 when the study is full; an MTurk
                                preview (``assignmentId=ASSIGNMENT_ID_NOT_AVAILABLE``) gets a preview
                                page and no slot
    ``GET /p/{token}``          the participant's page (static HTML + JS from ``static/``)
    ``GET /admin/{admin}``      progress per participant and world
JSON API (what the page itself uses)
    ``GET  /api/{token}/start``   the participant's state: consent text and choice, comprehension
                                  questions (without their answers), progress, completion
    ``POST /api/{token}/consent`` ``{"consent": true|false}``: recorded once, with its time
    ``POST /api/{token}/comprehension``  ``{"answers": [i, ...]}``: one attempt, recorded
    ``GET  /api/{token}/task``    the current task, or ``{"done": true, "completion_code", "redirect"}``;
                                  403 before consent (or comprehension), and after a decline
    ``POST /api/{token}/answer``  ``{"task": ID, "assignment": {...}}`` or ``{"task": ID, "ranking": [...]}``,
                                  with ``"client_ms"`` and an ``Idempotency-Key`` header
    ``GET  /api/{token}/image/{task}``  the task's paper-style PNG (agent mode: the own agent ringed)
    ``GET  /api/admin/{admin}/progress``  the admin page's numbers

Status codes: 200 stored (or a retry with the same ``Idempotency-Key`` of an answer already
stored); 400 ``{"error": ...}`` for an invalid body or a task that is not the current one;
403 before consent; 404 for an unknown token (or another participant's task); 409 when the
task was already answered; 410 when the study is full; 413 for a body over :data:`MAX_BODY`
bytes; 415 for a POST that is not ``application/json``. Every field is validated here,
whatever the page already checked. Every response, 404s included, carries
:data:`SECURITY_HEADERS` (:class:`SecurityHeaders`).
"""

from __future__ import annotations

import contextlib
import functools
import html
import json
import secrets
import time
from collections.abc import AsyncIterator, Awaitable, Callable
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..distance import Distances
from .answers import (
    AnswerError,
    client_time,
    parse_answer,
    practice_feedback,
    task_view,
    world_numbers,
)
from .pages import markdown_html, message_page, ringed_png
from .store import StudyStore, Task

if TYPE_CHECKING:  # starlette is imported by the routes, not when the CLI starts
    from starlette.requests import Request
    from starlette.responses import Response

#: Largest request body accepted, in bytes (a 26-agent assignment is under 400).
MAX_BODY = 8192
#: Longest platform id or idempotency key accepted.
MAX_ID = 100
#: The cookie that gives a browser its slot again on the join link of a study without a platform.
SLOT_COOKIE = "goalassign_slot"

SECURITY_HEADERS = {
    "Cache-Control": "no-store",
    "X-Content-Type-Options": "nosniff",
    "Referrer-Policy": "no-referrer",
    "X-Frame-Options": "DENY",
    "Cross-Origin-Opener-Policy": "same-origin",
    "Cross-Origin-Resource-Policy": "same-origin",
}
PAGE_CSP = ("default-src 'self'; img-src 'self'; style-src 'self'; script-src 'self'; frame-ancestors 'none'; "
            "form-action 'self'; base-uri 'none'")
STATIC_FILES = {"study.js": "text/javascript; charset=utf-8", "study.css": "text/css; charset=utf-8"}


def _static(name: str) -> bytes:
    return resources.files("goalassign.study").joinpath("static", name).read_bytes()


class StudyApp:
    """The state behind the routes: the store, the study file, worlds and their distances.

    Built once by :func:`build_app` and kept as ``app.state.study``; every route reads it
    from there (:func:`_study`).
    """

    def __init__(self, folder: str | Path, *, clock: Callable[[], float] = time.time,
                 public_url: str | None = None) -> None:
        self.folder = Path(folder)
        self.store = StudyStore(self.folder, clock=clock)
        self.cfg = self.store.config()
        #: The address participants use (``serve --public-url``), else the study file's ``base_url``.
        self.public_url = (public_url or self.cfg.base_url).rstrip("/")
        self.admin_token = self.store.meta("admin_token") or ""
        self.join_token = self.store.meta("join_token") or ""
        consent = self.store.meta("consent")
        self.consent_html = None if consent is None else markdown_html(consent)
        self.worlds = self.store.worlds(practice=True, attention=True)
        self.distances = {w: Distances(sc) for w, sc in self.worlds.items()}
        self.page = _static("participant.html")
        self.static = {name: _static(name) for name in STATIC_FILES}

    def close(self) -> None:
        self.store.close()


class SecurityHeaders:
    """ASGI middleware: every HTTP response gets :data:`SECURITY_HEADERS` (those it lacks)."""

    def __init__(self, app: Any) -> None:
        self.app = app
        self.extra = [(k.lower().encode(), v.encode()) for k, v in SECURITY_HEADERS.items()]

    async def __call__(self, scope: Any, receive: Any, send: Any) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return

        async def send_with_headers(message: Any) -> None:
            if message["type"] == "http.response.start":
                have = {k.lower() for k, _ in message.get("headers", [])}
                message = {**message, "headers": [*message.get("headers", []),
                                                   *[(k, v) for k, v in self.extra if k not in have]]}
            await send(message)

        await self.app(scope, receive, send_with_headers)


def build_app(folder: str | Path, *, clock: Callable[[], float] = time.time, public_url: str | None = None) -> Any:
    """The Starlette application serving the study in ``folder``: its routes and its state.

    ``clock`` gives the server times stored (a test fixes it); ``public_url`` is the address
    the admin page gives for the join link (default: the study file's ``base_url``).
    """
    from starlette.applications import Starlette
    from starlette.middleware import Middleware
    from starlette.routing import Route

    routes = [
        Route("/", index),
        Route("/join/{link}", join),
        Route("/p/{token}", participant_page),
        Route("/static/{name}", static_file),
        Route("/api/admin/{admin}/progress", admin_progress),
        Route("/admin/{admin}", admin_page),
        Route("/api/{token}/start", start_state),
        Route("/api/{token}/consent", post_consent, methods=["POST"]),
        Route("/api/{token}/comprehension", post_comprehension, methods=["POST"]),
        Route("/api/{token}/task", current_task),
        Route("/api/{token}/answer", post_answer, methods=["POST"]),
        Route("/api/{token}/image/{task}", task_image),
    ]
    state = StudyApp(folder, clock=clock, public_url=public_url)
    app = Starlette(routes=routes, exception_handlers={404: not_found, 405: method_not_allowed}, lifespan=lifespan,
                    middleware=[Middleware(SecurityHeaders)])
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
    study = _study(request)
    return bool(study.admin_token) and secrets.compare_digest(
        str(request.path_params["admin"]).encode(), study.admin_token.encode())


def _passed(p: dict[str, Any]) -> bool:
    """The participant has answered every comprehension question right in one attempt."""
    return any(a.get("passed") for a in json.loads(p.get("comprehension") or "[]"))


def _exit_info(study: StudyApp, declined: bool) -> dict[str, Any]:
    """The end of the study for a participant: the code and the redirect (completion or decline)."""
    if declined:
        return {"declined": True, "decline_code": study.cfg.decline.code, "redirect": study.cfg.decline.url()}
    return {"completion_code": study.cfg.completion.code, "redirect": study.cfg.completion.url()}


def _gate(study: StudyApp, p: dict[str, Any]) -> Response | None:
    """The 403 of a participant who may not see tasks yet (no consent, declined, comprehension), or None."""
    if study.consent_html is not None and p["consent"] is None:
        return _json({"error": "give or decline consent first", "step": "consent"}, 403)
    if p["consent"] == 0:
        return _json({"error": "you declined to take part; there are no tasks", "step": "declined",
                      **_exit_info(study, True)}, 403)
    if study.cfg.comprehension and not _passed(p):
        return _json({"error": "answer the questions about the instructions first", "step": "comprehension"}, 403)
    return None


def _json_only(request: Request) -> Response | None:
    """415 unless the request says its body is ``application/json``."""
    ctype = request.headers.get("content-type", "").split(";")[0].strip().lower()
    return None if ctype == "application/json" else _error(415, "send the body as application/json")


async def _json_body(request: Request) -> tuple[Any, Response | None]:
    """``(parsed JSON body, None)``, or ``(None, the error response)``: 415, 400 or 413."""
    bad = _json_only(request)
    if bad is not None:
        return None, bad
    raw = await _read_body(request)
    if not isinstance(raw, bytes):
        return None, raw
    try:
        return json.loads(raw.decode("utf-8")), None
    except (UnicodeDecodeError, ValueError, RecursionError):
        return None, _error(400, "the body must be JSON")


# --- participant routes -------------------------------------------------------------------------


async def index(request: Request) -> Response:
    """``GET /``: a line telling a visitor to open their link."""
    from starlette.responses import PlainTextResponse

    return PlainTextResponse("goalassign study server: open the link you were given.\n",
                             headers=SECURITY_HEADERS)


def _page(status: int, title: str, text: str, **kw: Any) -> Response:
    """A small HTML page (:func:`~goalassign.study.pages.message_page`) with ``status``."""
    from starlette.responses import Response

    return Response(message_page(title, text, **kw), status_code=status, media_type="text/html; charset=utf-8",
                    headers={**SECURITY_HEADERS, "Content-Security-Policy": PAGE_CSP})


def _platform_params(study: StudyApp, request: Request) -> tuple[str | None, dict[str, str]] | Response:
    """(platform participant id, every platform parameter given) of a join request, or a 400 page."""
    names = study.cfg.params()
    if names is None:
        return None, {}
    got: dict[str, str] = {}
    for key in (names.pid, names.study, names.session):
        value = request.query_params.get(key) if key else None
        if value is None:
            continue
        if not value or len(value) > MAX_ID or not value.isprintable():
            return _page(400, "Link not valid", f"The link's {key} is not a valid id.")
        got[key] = value
    if names.pid not in got:
        return _page(400, "Link not complete", f"This study link must be opened from the study platform "
                     f"(it needs the {names.pid} parameter).")
    return got[names.pid], got


#: The ``assignmentId`` Mechanical Turk sends while a worker previews a task (no ``workerId`` yet).
MTURK_PREVIEW = "ASSIGNMENT_ID_NOT_AVAILABLE"


async def join(request: Request) -> Response:
    """``GET /join/{link}``: a free slot for this visitor (the same platform id: the same slot), 303 to its page."""
    from starlette.responses import RedirectResponse

    study = _study(request)
    if not study.join_token or not secrets.compare_digest(str(request.path_params["link"]).encode(),
                                                          study.join_token.encode()):
        return _unknown_link()
    if study.cfg.platform == "mturk" and request.query_params.get("assignmentId") == MTURK_PREVIEW:
        return _page(200, "Study preview", "This is a preview of the study: you will choose goals for agents "
                     "on small grids. Accept the task on Mechanical Turk to take part; no place is kept for a "
                     "preview.")
    got = _platform_params(study, request)
    if not isinstance(got, tuple):
        return got
    # without a platform id, this browser's earlier slot (a cookie sent to /join only) is its slot again
    earlier = request.cookies.get(SLOT_COOKIE, "") if got[0] is None else ""
    token = earlier if earlier and study.store.participant_by_token(earlier) else study.store.join(*got)
    if token is None:
        return _page(410, "This study is full", "Every place in this study is taken. Thank you for your interest; "
                     "please return the study on your platform.")
    response = RedirectResponse(f"/p/{token}", status_code=303, headers=SECURITY_HEADERS)
    if got[0] is None:
        response.set_cookie(SLOT_COOKIE, token, max_age=30 * 86400, path="/join/", httponly=True, samesite="strict",
                            secure=request.url.scheme == "https" or request.headers.get("x-forwarded-proto") == "https")
    return response


async def participant_page(request: Request) -> Response:
    """``GET /p/{token}``: the participant's page (the same static HTML for everyone)."""
    if _person(request) is None:
        return _unknown_link()
    return _html(_study(request).page)


async def static_file(request: Request) -> Response:
    """``GET /static/{name}``: the page's script and style sheet."""
    from starlette.responses import Response

    name = str(request.path_params["name"])
    if name not in STATIC_FILES:
        return _error(404, "not found")
    return Response(_study(request).static[name], media_type=STATIC_FILES[name], headers=SECURITY_HEADERS)


def _done(study: StudyApp, progress: dict[str, int]) -> dict[str, Any]:
    """The answer of a finished participant: done, the completion code and redirect."""
    return {"done": True, "title": study.cfg.title, "progress": progress, **_exit_info(study, False)}


async def start_state(request: Request) -> Response:
    """``GET /api/{token}/start``: what the page shows first (consent, questions, resume, end)."""
    study = _study(request)
    p = _person(request)
    if p is None:
        return _error(404, "unknown token")
    if p["claimed_at"] is None:
        study.store.claim(p["id"])
    first = study.store.current_task(p["id"], show=False)
    out: dict[str, Any] = {
        "title": study.cfg.title, "mode": study.cfg.mode, "progress": _progress_of(study, p["id"]),
        "consent": study.consent_html, "consent_given": None if p["consent"] is None else bool(p["consent"]),
        "comprehension": [{"question": q.question, "options": q.options} for q in study.cfg.comprehension],
        "comprehension_passed": _passed(p), "practice": bool(first and first.practice), "done": first is None,
    }
    if p["consent"] == 0:
        out.update(_exit_info(study, True))
    elif first is None:
        out.update(_exit_info(study, False))
    return _json(out)


PersonPost = Callable[["StudyApp", dict[str, Any], Any], Awaitable["Response"]]


def _person_post(handler: PersonPost) -> Callable[[Request], Awaitable[Response]]:
    """A participant's POST endpoint: ``handler(study, participant, parsed JSON body)`` runs once the path's
    token is known (else 404) and the body is JSON (else :func:`_json_body`'s error)."""

    @functools.wraps(handler)
    async def endpoint(request: Request) -> Response:
        p = _person(request)
        if p is None:
            return _error(404, "unknown token")
        body, bad = await _json_body(request)
        return bad if bad is not None else await handler(_study(request), p, body)

    return endpoint


@_person_post
async def post_consent(study: StudyApp, p: dict[str, Any], body: Any) -> Response:
    """``POST /api/{token}/consent``: ``{"consent": true|false}``, recorded once with its time."""
    if not isinstance(body, dict) or set(body) != {"consent"} or not isinstance(body["consent"], bool):
        return _error(400, 'the body must be {"consent": true} or {"consent": false}')
    if study.consent_html is None:
        return _error(400, "this study has no consent step")
    stood = study.store.record_consent(p["id"], body["consent"])
    if stood != body["consent"]:
        return _error(409, f"consent was already {'given' if stood else 'declined'}")
    return _json({"consent": stood, **(_exit_info(study, True) if not stood else {})})


@_person_post
async def post_comprehension(study: StudyApp, p: dict[str, Any], body: Any) -> Response:
    """``POST /api/{token}/comprehension``: ``{"answers": [i, ...]}``, one attempt; ``{"passed", "attempts"}``."""
    qs = study.cfg.comprehension
    answers = body.get("answers") if isinstance(body, dict) and set(body) == {"answers"} else None
    if not isinstance(answers, list) or len(answers) != len(qs) or any(
            type(a) is not int or not 0 <= a < len(q.options) for a, q in zip(answers, qs, strict=False)):
        return _error(400, f'the body must be {{"answers": [...]}} with one option index per question ({len(qs)})')
    if study.consent_html is not None and p["consent"] != 1:
        return _json({"error": "give consent first", "step": "consent"}, 403)
    passed = all(a == q.answer for a, q in zip(answers, qs, strict=True))
    attempts = study.store.record_comprehension(p["id"], answers, passed)
    return _json({"passed": passed, "attempts": attempts})


def _labels(study: StudyApp, p: dict[str, Any], t: Task) -> dict[str, Any]:
    """The counts the page's title needs: world n of N (worlds, not tasks) and agent a of k."""
    n, total = world_numbers(study.store.tasks(participant=p["id"]), t)
    return {"world_number": n, "worlds_total": total, "trial": t.position}


async def current_task(request: Request) -> Response:
    """``GET /api/{token}/task``: the participant's current task, or the end (with the completion code)."""
    study = _study(request)
    p = _person(request)
    if p is None:
        return _error(404, "unknown token")
    gate = _gate(study, p)
    if gate is not None:
        return gate
    progress = _progress_of(study, p["id"])
    # ?peek=1 (the instruction screen) does not start the task's clock
    peek = request.query_params.get("peek") == "1"
    if not peek and p["claimed_at"] is None:
        study.store.claim(p["id"])
    t = study.store.current_task(p["id"], show=not peek)
    if t is None:
        return _json(_done(study, progress))
    cond = study.cfg.condition(p["condition"])
    declared = (study.store.declared(t.team, t.world, exclude_agent=t.agent)
                if study.cfg.mode == "agent" and cond.others == "declared" and not t.attention else None)
    view = task_view(t, study.worlds[t.world], study.distances[t.world], cond, mode=study.cfg.mode,
                     image_url=f"/api/{request.path_params['token']}/image/{t.id}", declared=declared)
    view.update(_labels(study, p, t), title=study.cfg.title, progress=progress)
    return _json(view)


def _image(study: StudyApp, t: Task) -> bytes:
    """The task's PNG: the world's image; in agent mode one with the participant's agent ringed
    (rendered on first use and kept beside the others)."""
    if t.agent is None:
        return (study.folder / "images" / f"{t.world}.png").read_bytes()
    path = study.folder / "images" / f"{t.world}.agent{t.agent}.png"
    if not path.is_file():
        from ..fileio import write_atomic

        write_atomic(path, ringed_png(study.worlds[t.world], t.agent))
    return path.read_bytes()


async def task_image(request: Request) -> Response:
    """``GET /api/{token}/image/{task}``: the task's PNG, for the participant's own tasks only."""
    from starlette.concurrency import run_in_threadpool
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
    data = await run_in_threadpool(_image, study, t)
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


def _answer_key(request: Request) -> tuple[str | None, Response | None]:
    """``(the Idempotency-Key header or None, None)``, or ``(None, a 400)`` for a bad key."""
    key = request.headers.get("idempotency-key")
    if key is not None and (not key or len(key) > MAX_ID or not key.isprintable()):
        return None, _error(400, f"Idempotency-Key must have 1 to {MAX_ID} printable characters")
    return key, None


def _accepted(study: StudyApp, p: dict[str, Any], t: Task, stored: dict[str, Any], *, replayed: bool) -> Response:
    """The 200 of a stored (or replayed) answer; a practice answer gets its feedback."""
    out: dict[str, Any] = {"ok": True, "task": t.id, "replayed": replayed, "progress": _progress_of(study, p["id"])}
    if t.practice:
        out["feedback"] = practice_feedback(study.worlds[t.world], study.distances[t.world], stored, t.agent,
                                            study.cfg.max_steps)
    return _json(out)


async def post_answer(request: Request) -> Response:
    """``POST /api/{token}/answer``: validate the answer to the current task and store it, once.

    The answer is stored by one ``UPDATE ... WHERE answer IS NULL`` in its own SQLite
    transaction (:meth:`StudyStore.store_answer`): a second submission gets 409, unless it
    carries the ``Idempotency-Key`` that stored the same answer (a retry: 200, stored once).
    """
    study = _study(request)
    p = _person(request)
    if p is None:
        return _error(404, "unknown token")
    key, bad_key = _answer_key(request)
    body, bad = await _json_body(request)
    gate = bad or bad_key or _gate(study, p)
    if gate is not None:
        return gate
    return _store(study, p, body, key)


def _store(study: StudyApp, p: dict[str, Any], body: Any, key: str | None) -> Response:
    """Validate ``body`` against the participant's current task and store it (see :func:`post_answer`)."""
    if isinstance(body, dict) and type(body.get("task")) is int:
        t = study.store.task(body["task"]) if 0 <= body["task"] < 2**62 else None
    else:
        t = None
    current = study.store.current_task(p["id"], show=False)
    if t is None or t.participant != p["id"]:
        t = current  # validate the fields against the current task; a wrong id is refused below
        if t is None:
            return _error(409, "every task is already answered")
    try:
        stored = parse_answer(body, t, study.worlds[t.world], mode=study.cfg.mode)
    except AnswerError as exc:
        return _error(400, str(exc))
    if t.answer is None and (current is None or t.id != current.id):
        t = study.store.task(t.id) or t  # answered just now by a concurrent submit (a retry)?
    if t.answer is not None:
        if key is not None and t.answer_key == key and t.answer == stored:
            return _accepted(study, p, t, stored, replayed=True)
        return _error(409, f"task {t.id} is already answered")
    if current is None or body["task"] != current.id:
        return _error(400, f"wrong task: the current task is {current.id if current else 'none'}")
    ms, flag = client_time(body)
    outcome = study.store.store_answer(current.id, stored, key=key, client_ms=ms, client_flag=flag)
    if outcome == "conflict":
        return _error(409, f"task {current.id} is already answered")
    return _accepted(study, p, current, stored, replayed=outcome == "replayed")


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
    join = (f'<p>Join link: <code id="join">{e(study.public_url)}/join/{e(study.join_token)}</code>'
            f' ({len(study.store.withdrawals())} withdrawn)</p>' if study.join_token else "")
    return f"""<!DOCTYPE html><html lang="en"><head><meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>{e(study.cfg.title)}: progress</title><link rel="stylesheet" href="/static/study.css"></head>
<body class="admin"><main><h1>{e(study.cfg.title)}: progress</h1>
<p>Mode {e(study.cfg.mode)}; {len(data['participants'])} participants; {done} of {total} scored tasks answered.
Reload to refresh.</p>{join}
<div class="scroll"><table id="progress"><thead><tr><th>participant</th><th>condition</th><th>team</th>
<th>answered</th>{head}</tr></thead><tbody>{''.join(rows)}</tbody></table></div></main></body></html>"""


# --- errors -------------------------------------------------------------------------------------


async def not_found(request: Request, exc: Exception) -> Response:
    """Any unrouted path: ``{"error": "not found"}``, 404."""
    return _error(404, "not found")


async def method_not_allowed(request: Request, exc: Exception) -> Response:
    """A route asked with the wrong method: ``{"error": "method not allowed"}``, 405."""
    return _error(405, "method not allowed")
