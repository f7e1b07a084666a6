"""The review web app: server-rendered pages (Jinja2) plus a small JSON API.

Every route except ``GET/POST /login`` needs a session cookie or a bearer token; every
cookie-authenticated POST needs the session's CSRF token. Path and query parameters are
parsed strictly (ids are integers, sources and statuses come from fixed sets): anything else
is a 404 before any file or row is read. Videos are served by ``(item id, camera number)``.
"""

from __future__ import annotations

import datetime as dt
import html
import json
import secrets
from pathlib import Path
from typing import Any

from fastapi import FastAPI, HTTPException, Request
from fastapi.responses import FileResponse, HTMLResponse, JSONResponse, RedirectResponse, Response
from fastapi.templating import Jinja2Templates
from starlette.exceptions import HTTPException as StarletteHTTPException

from finevla_pipeline.review import security
from finevla_pipeline.review.dimensions import DIMENSION_KEYS, DIMENSIONS, VerdictError
from finevla_pipeline.review.media import item_videos
from finevla_pipeline.review.store import Item, ReviewStore, utcnow

TEMPLATES = Path(__file__).resolve().parent / "templates"
SESSION_COOKIE = "finevla_session"
LOGIN_COOKIE = "finevla_login"
STATUSES = ("pending", "approved", "rejected")
# the login page shows only these fixed messages (``/login?error=<code>``), never the query text
LOGIN_ERRORS = {"credentials": "Wrong name or password (or too many failed attempts: wait "
                               "15 minutes)."}


class NotAuthenticated(Exception):
    def __init__(self, api: bool):
        self.api = api


def _int_or_404(value: str) -> int:
    if not value.isdigit() or len(value) > 12:
        raise HTTPException(404, "not found")
    return int(value)


def item_json(it: Item, videos: bool = False) -> dict[str, Any]:
    out = {
        "id": it.id, "source": it.source, "episode_id": it.episode_id,
        "episode_index": it.episode_index, "task": it.task, "cluster": it.cluster,
        "cluster_size": it.cluster_size, "is_representative": it.is_representative,
        "status": it.status, "version": it.version, "lease_owner": it.lease_owner,
        "lease_expires": it.lease_expires.isoformat() + "Z" if it.lease_expires else None,
        "draft_steps": it.draft_steps, "final_steps": it.final_steps, "verdicts": it.verdicts,
        "decision": it.decision, "note": it.note, "reviewer": it.reviewer,
        "decided_at": it.decided_at.isoformat() + "Z" if it.decided_at else None,
        "edit_distance": it.edit_distance,
    }
    if videos:
        out["videos"] = [{"camera": i, "key": v.key, "from_s": v.from_s, "to_s": v.to_s,
                          "url": f"/items/{it.id}/video/{i}"}
                         for i, v in enumerate(item_videos(it))]
    return out


def create_app(store: ReviewStore, *, cookie_secure: bool = False) -> FastAPI:
    app = FastAPI(title="FineVLA review", docs_url=None, redoc_url=None, openapi_url=None)
    templates = Jinja2Templates(directory=str(TEMPLATES))
    login_csrf = security.LoginCsrf(store.setting("secret", lambda: secrets.token_urlsafe(48)))
    app.state.store = store

    # -- plumbing --------------------------------------------------------------------
    @app.exception_handler(NotAuthenticated)
    async def _unauth(request: Request, exc: NotAuthenticated) -> Response:
        if exc.api:
            return JSONResponse({"detail": "authentication required"}, status_code=401,
                                headers={"WWW-Authenticate": "Bearer"})
        return RedirectResponse("/login", status_code=303)

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException) -> Response:
        if request.url.path.startswith("/api/") or exc.status_code == 404:
            return JSONResponse({"detail": exc.detail}, status_code=exc.status_code)
        return HTMLResponse(f"<h1>{exc.status_code}</h1><p>{html.escape(str(exc.detail))}</p>",
                            status_code=exc.status_code)

    @app.middleware("http")
    async def _headers(request: Request, call_next: Any) -> Response:
        request.state.nonce = secrets.token_urlsafe(16)
        resp = await call_next(request)
        resp.headers["X-Content-Type-Options"] = "nosniff"
        resp.headers["X-Frame-Options"] = "DENY"
        resp.headers["Referrer-Policy"] = "same-origin"
        resp.headers["Cache-Control"] = resp.headers.get("Cache-Control", "no-store")
        resp.headers["Content-Security-Policy"] = (
            "default-src 'self'; script-src 'nonce-" + request.state.nonce + "'; "
            "style-src 'self' 'unsafe-inline'; img-src 'self' data:; media-src 'self'; "
            "frame-ancestors 'none'; form-action 'self'; base-uri 'none'")
        return resp

    def principal(request: Request, api: bool) -> security.Principal:
        auth = request.headers.get("authorization", "")
        if auth.lower().startswith("bearer "):
            p = security.principal_from_token(store, auth[7:].strip())
        else:
            p = security.principal_from_session(store, request.cookies.get(SESSION_COOKIE))
        if p is None:
            raise NotAuthenticated(api)
        return p

    def check_csrf(p: security.Principal, given: str | None) -> None:
        if p.csrf_token is None:  # bearer client: no ambient credentials to forge
            return
        if not security.csrf_ok(p.csrf_token, given):
            raise HTTPException(403, "missing or wrong CSRF token")

    async def posted_form(request: Request) -> tuple[security.Principal, Any]:
        """The signed-in user and the form of a browser POST, its CSRF token checked."""
        p = principal(request, api=False)
        form = await request.form()
        check_csrf(p, _s(form.get("csrf_token")))
        return p, form

    def get_item(item_id: str) -> Item:
        it = store.item(_int_or_404(item_id))
        if it is None:
            raise HTTPException(404, "not found")
        return it

    def source_filter(source: str | None) -> str | None:
        if not source:
            return None
        if source not in store.sources():
            raise HTTPException(404, "not found")
        return source

    def status_filter(status: str | None, default: str | None = "pending") -> str | None:
        if status is None:
            return default
        if status == "all":
            return None
        if status not in STATUSES:
            raise HTTPException(404, "not found")
        return status

    def render(request: Request, name: str, p: security.Principal, code: int = 200,
               **ctx: Any) -> HTMLResponse:
        return templates.TemplateResponse(request, name, {
            "me": p.name, "csrf": p.csrf_token or "", "nonce": request.state.nonce, **ctx},
            status_code=code)

    # -- login -----------------------------------------------------------------------
    @app.get("/login", response_class=HTMLResponse)
    def login_page(request: Request, error: str = "") -> Response:
        nonce, token = login_csrf.issue()
        resp = templates.TemplateResponse(request, "login.html", {
            "csrf": token, "error": LOGIN_ERRORS.get(error, ""), "nonce": request.state.nonce})
        resp.set_cookie(LOGIN_COOKIE, nonce, httponly=True, samesite="strict",
                        secure=cookie_secure, max_age=3600)
        return resp

    @app.post("/login")
    async def login_post(request: Request) -> Response:
        form = await request.form()
        if not login_csrf.check(request.cookies.get(LOGIN_COOKIE), _s(form.get("csrf_token"))):
            raise HTTPException(403, "missing or wrong CSRF token")
        res = security.login(store, _s(form.get("name"))[:64], _s(form.get("password")))
        if res is None:
            return RedirectResponse("/login?error=credentials", status_code=303)
        sid, _p = res
        resp = RedirectResponse("/", status_code=303)
        resp.set_cookie(SESSION_COOKIE, sid, httponly=True, samesite="strict",
                        secure=cookie_secure, max_age=int(security.SESSION_HOURS * 3600))
        resp.delete_cookie(LOGIN_COOKIE)
        return resp

    @app.post("/logout")
    async def logout(request: Request) -> Response:
        await posted_form(request)
        security.logout(store, request.cookies.get(SESSION_COOKIE, ""))
        resp = RedirectResponse("/login", status_code=303)
        resp.delete_cookie(SESSION_COOKIE)
        return resp

    # -- pages -----------------------------------------------------------------------
    @app.get("/", response_class=HTMLResponse)
    def queue_page(request: Request, source: str | None = None,
                   status: str | None = None) -> Response:
        p = principal(request, api=False)
        src, st = source_filter(source), status_filter(status)
        progress = {s: store.progress(s) for s in store.sources()}
        return render(request, "queue.html", p, items=store.queue(src, st), source=src or "",
                      status=st or "all", progress=progress, overall=store.progress(),
                      sources=list(progress), statuses=STATUSES, now=utcnow())

    @app.get("/dashboard", response_class=HTMLResponse)
    def dashboard_page(request: Request) -> Response:
        p = principal(request, api=False)
        return render(request, "dashboard.html", p, dash=store.dashboard())

    @app.get("/next")
    def next_item(request: Request, after: str | None = None) -> Response:
        p = principal(request, api=False)
        it = store.next_pending(p.name, _int_or_404(after) if after else None)
        return RedirectResponse(f"/items/{it.id}" if it else "/?status=pending", status_code=303)

    @app.get("/items/{item_id}", response_class=HTMLResponse)
    def item_page(request: Request, item_id: str) -> Response:
        p = principal(request, api=False)
        it = get_item(item_id)
        lease = store.acquire_lease(it.id, p.name) if it.status == "pending" else None
        return _item_view(request, p, lease.item if lease and lease.item else it,
                          lease_msg=lease.message if lease else "")

    def _item_view(request: Request, p: security.Principal, it: Item, status: int = 200,
                   **ctx: Any) -> HTMLResponse:
        slots = json.loads(it.draft_slots_json) if it.draft_slots_json else {}
        spans = {k: (v.get("_span_s") if isinstance(v, dict) else None)
                 for k, v in (slots or {}).items()}
        steps = ctx.pop("steps", None) or list((it.final_steps or it.draft_steps).values())
        mine = it.status == "pending" and (it.lease_owner in (None, p.name) or (
            it.lease_expires is not None and it.lease_expires < utcnow()))
        return render(request, "item.html", p, code=status, item=it, videos=item_videos(it),
                      steps=steps, spans=[spans.get(f"Step{i + 1}") for i in range(len(steps))],
                      dims=DIMENSIONS, verdicts=ctx.pop("verdicts", None) or it.verdicts,
                      note=ctx.pop("note", None) or it.note or "", editable=mine,
                      progress=store.progress(it.source), **ctx)

    @app.post("/items/{item_id}/decision")
    async def decision_form(request: Request, item_id: str) -> Response:
        p, form = await posted_form(request)
        it = get_item(item_id)
        steps = [_s(v) for v in form.getlist("steps")]
        verdicts = {k: _s(form.get(f"verdict_{k}")) for k in DIMENSION_KEYS}
        note, action = _s(form.get("note"))[:4000], _s(form.get("action"))
        version = _s(form.get("version"))
        if not version.isdigit():
            raise HTTPException(400, "version missing")
        try:
            res = store.decide(it.id, p.name, action, base_version=int(version), steps=steps,
                               verdicts=verdicts, note=note)
        except VerdictError as err:
            return _item_view(request, p, it, status=422, error=str(err), steps=steps,
                              verdicts=verdicts, note=note)
        if not res.ok:
            return _item_view(request, p, res.item, status=409, conflict=res.message,
                              mine_steps=steps, mine_verdicts=verdicts, mine_note=note,
                              mine_action=action)
        return RedirectResponse(f"/next?after={it.id}", status_code=303)

    @app.post("/items/{item_id}/release")
    async def release_form(request: Request, item_id: str) -> Response:
        p, _form = await posted_form(request)
        it = get_item(item_id)
        store.release_lease(it.id, p.name)
        return RedirectResponse("/", status_code=303)

    @app.get("/items/{item_id}/video/{camera}")
    def video(request: Request, item_id: str, camera: str) -> Response:
        principal(request, api=False)
        it = get_item(item_id)
        cam = _int_or_404(camera)
        vids = item_videos(it)
        if cam >= len(vids):
            raise HTTPException(404, "not found")
        return FileResponse(vids[cam].path, media_type="video/mp4",
                            headers={"Cache-Control": "private, max-age=3600"})

    _add_api(app, store, principal, check_csrf, get_item, source_filter, status_filter)
    return app


def _s(v: Any) -> str:
    return v if isinstance(v, str) else ""


def _steps_ok(steps: Any) -> bool:
    """``null``, a list of strings or a ``{"Step1": str, ...}`` object (a ``null`` or number
    inside would otherwise be saved as the text "None" or "3")."""
    if steps is None:
        return True
    if isinstance(steps, dict):
        return all(isinstance(k, str) and isinstance(v, str) for k, v in steps.items())
    return isinstance(steps, list) and all(isinstance(v, str) for v in steps)


def _add_api(app: FastAPI, store: ReviewStore, principal: Any, check_csrf: Any, get_item: Any,
             source_filter: Any, status_filter: Any) -> None:
    @app.get("/api/me")
    def me(request: Request) -> dict[str, Any]:
        p = principal(request, api=True)
        return {"name": p.name}

    @app.get("/api/items")
    def list_items(request: Request, source: str | None = None,
                   status: str | None = None) -> dict[str, Any]:
        principal(request, api=True)
        src, st = source_filter(source), status_filter(status)
        return {"items": [item_json(it) for it in store.queue(src, st)],
                "progress": store.progress(src)}

    @app.get("/api/items/{item_id}")
    def get_one(request: Request, item_id: str) -> dict[str, Any]:
        principal(request, api=True)
        return item_json(get_item(item_id), videos=True)

    @app.get("/api/items/{item_id}/audit")
    def audit(request: Request, item_id: str) -> dict[str, Any]:
        principal(request, api=True)
        it = get_item(item_id)
        return {"entries": [{"id": a.id, "at": a.at.isoformat() + "Z", "actor": a.actor,
                             "action": a.action, "detail": json.loads(a.detail_json)}
                            for a in store.audit_entries(item_id=it.id)]}

    @app.post("/api/items/{item_id}/lease")
    def lease(request: Request, item_id: str) -> Response:
        p = principal(request, api=True)
        check_csrf(p, request.headers.get("x-csrf-token"))
        it = get_item(item_id)
        res = store.acquire_lease(it.id, p.name)
        body = {"ok": res.ok, "message": res.message,
                "item": item_json(res.item) if res.item else None}
        return JSONResponse(body, status_code=200 if res.ok else 409)

    @app.post("/api/items/{item_id}/release")
    def release(request: Request, item_id: str) -> dict[str, Any]:
        p = principal(request, api=True)
        check_csrf(p, request.headers.get("x-csrf-token"))
        store.release_lease(get_item(item_id).id, p.name)
        return {"ok": True}

    @app.post("/api/items/{item_id}/decision")
    async def decide(request: Request, item_id: str) -> Response:
        p = principal(request, api=True)
        check_csrf(p, request.headers.get("x-csrf-token"))
        it = get_item(item_id)
        try:
            body = await request.json()
        except ValueError:
            raise HTTPException(400, "expected a JSON body") from None
        if not isinstance(body, dict) or type(body.get("version")) is not int or \
                not _steps_ok(body.get("steps")) or \
                not isinstance(body.get("verdicts") or {}, dict):
            raise HTTPException(400, "expected {action, version: int, steps: list|null, "
                                     "verdicts: {dimension: pass|fail|na}, note}")
        try:
            res = store.decide(it.id, p.name, str(body.get("action", "")),
                               base_version=body["version"], steps=body.get("steps"),
                               verdicts=dict(body.get("verdicts") or {}),
                               note=str(body.get("note") or ""))
        except VerdictError as err:
            return JSONResponse({"ok": False, "error": str(err)}, status_code=422)
        return JSONResponse({"ok": res.ok, "outcome": res.outcome, "message": res.message,
                             "item": item_json(res.item)}, status_code=200 if res.ok else 409)

    @app.get("/api/dashboard")
    def dashboard(request: Request) -> dict[str, Any]:
        principal(request, api=True)
        return store.dashboard()


def fmt_time(t: dt.datetime | None) -> str:
    return f"{t:%Y-%m-%d %H:%M:%S} UTC" if t else ""
