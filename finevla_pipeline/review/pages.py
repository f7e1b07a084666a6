"""The review app's server-rendered pages and their form posts (one router).

Opening an item (``GET /items/{id}``) changes nothing; the page takes the lease with an
explicit ``POST /items/{id}/lease`` (its script does so on load, the button without it).
"""

from __future__ import annotations

import json
from typing import Annotated, Any

from fastapi import APIRouter, Depends, HTTPException, Request
from fastapi.responses import FileResponse, HTMLResponse, RedirectResponse, Response
from starlette.datastructures import FormData

from finevla_pipeline.review import security
from finevla_pipeline.review.deps import (
    SESSION_COOKIE,
    Form,
    form_str,
    form_writer,
    get_store,
    page_principal,
    parse_id,
    parse_version,
    path_item,
)
from finevla_pipeline.review.dimensions import DIMENSION_KEYS, DIMENSIONS, VerdictError
from finevla_pipeline.review.media import item_videos
from finevla_pipeline.review.store import Item, utcnow
from finevla_pipeline.review.views import (
    STATUSES,
    lease_message,
    source_filter,
    status_filter,
)

LOGIN_COOKIE = "finevla_login"
# the login page shows only these fixed messages (``/login?error=<code>``), never the query text
LOGIN_ERRORS = {"credentials": "Wrong name or password (or too many failed attempts: wait "
                               "15 minutes)."}
router = APIRouter()
Viewer = Annotated[security.Principal, Depends(page_principal)]
Posted = Annotated[tuple[security.Principal, FormData], Depends(form_writer)]
PathItem = Annotated[Item, Depends(path_item)]


def render(request: Request, name: str, p: security.Principal | None, code: int = 200,
           **ctx: Any) -> HTMLResponse:
    base = {"nonce": request.state.nonce}
    if p is not None:
        base.update(me=p.name, csrf=p.csrf_token or "")
    return request.app.state.templates.TemplateResponse(request, name, {**base, **ctx},
                                                        status_code=code)


# -- login ---------------------------------------------------------------------------
@router.get("/login", response_class=HTMLResponse)
def login_page(request: Request, error: str = "") -> Response:
    nonce, token = request.app.state.login_csrf.issue()
    resp = render(request, "login.html", None, csrf=token, error=LOGIN_ERRORS.get(error, ""))
    resp.set_cookie(LOGIN_COOKIE, nonce, httponly=True, samesite="strict",
                    secure=request.app.state.cookie_secure, max_age=3600)
    return resp


@router.post("/login")
def login_post(request: Request, form: Form) -> Response:
    state = request.app.state
    if not state.login_csrf.check(request.cookies.get(LOGIN_COOKIE),
                                  form_str(form, "csrf_token")):
        raise HTTPException(403, "missing or wrong CSRF token")
    res = security.login(state.store, form_str(form, "name")[:64],
                         form_str(form, "password")[:1024])
    if res is None:
        return RedirectResponse("/login?error=credentials", status_code=303)
    resp = RedirectResponse("/", status_code=303)
    resp.set_cookie(SESSION_COOKIE, res[0], httponly=True, samesite="strict",
                    secure=state.cookie_secure, max_age=int(security.SESSION_HOURS * 3600))
    resp.delete_cookie(LOGIN_COOKIE)
    return resp


@router.post("/logout")
def logout(request: Request, _posted: Posted) -> Response:
    security.logout(get_store(request), request.cookies.get(SESSION_COOKIE, ""))
    resp = RedirectResponse("/login", status_code=303)
    resp.delete_cookie(SESSION_COOKIE)
    return resp


# -- pages ---------------------------------------------------------------------------
@router.get("/", response_class=HTMLResponse)
def queue_page(request: Request, p: Viewer, source: str | None = None,
               status: str | None = None) -> Response:
    store = get_store(request)
    src, st = source_filter(store, source), status_filter(status)
    progress = {s: store.progress(s) for s in store.sources()}
    return render(request, "queue.html", p, items=store.queue(src, st), source=src or "",
                  status=st or "all", progress=progress, overall=store.progress(),
                  sources=list(progress), statuses=STATUSES, now=utcnow())


@router.get("/dashboard", response_class=HTMLResponse)
def dashboard_page(request: Request, p: Viewer) -> Response:
    return render(request, "dashboard.html", p, dash=get_store(request).dashboard())


@router.get("/next")
def next_item(request: Request, p: Viewer, after: str | None = None) -> Response:
    it = get_store(request).next_pending(p.name, parse_id(after) if after else None)
    return RedirectResponse(f"/items/{it.id}" if it else "/?status=pending", status_code=303)


@router.get("/items/{item_id}", response_class=HTMLResponse)
def item_page(request: Request, p: Viewer, it: PathItem) -> Response:
    return item_view(request, p, it, lease_msg=lease_message(it, p.name, utcnow()))


def item_view(request: Request, p: security.Principal, it: Item, status: int = 200,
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
                  holding=it.lease_owner == p.name, progress=get_store(request).progress(
                      it.source), **ctx)


@router.post("/items/{item_id}/lease")
def lease_form(request: Request, posted: Posted, it: PathItem) -> Response:
    res = get_store(request).acquire_lease(it.id, posted[0].name)
    if not res.ok:
        return item_view(request, posted[0], res.item or it, status=409, lease_msg=res.message)
    return RedirectResponse(f"/items/{it.id}", status_code=303)


@router.post("/items/{item_id}/decision")
def decision_form(request: Request, posted: Posted, it: PathItem) -> Response:
    p, form = posted
    steps = [v if isinstance(v, str) else "" for v in form.getlist("steps")]
    verdicts = {k: form_str(form, f"verdict_{k}") for k in DIMENSION_KEYS}
    note, action = form_str(form, "note"), form_str(form, "action")
    version = parse_version(form_str(form, "version"))
    try:
        res = get_store(request).decide(it.id, p.name, action, base_version=version,
                                        steps=steps, verdicts=verdicts, note=note)
    except VerdictError as err:
        return item_view(request, p, it, status=422, error=str(err), steps=steps[:64],
                         verdicts=verdicts, note=note[:4000])
    if not res.ok:
        return item_view(request, p, res.item, status=409, conflict=res.message,
                         mine_steps=steps, mine_verdicts=verdicts, mine_note=note,
                         mine_action=action)
    return RedirectResponse(f"/next?after={it.id}", status_code=303)


@router.post("/items/{item_id}/release")
def release_form(request: Request, posted: Posted, it: PathItem) -> Response:
    get_store(request).release_lease(it.id, posted[0].name)
    return RedirectResponse("/", status_code=303)


@router.get("/items/{item_id}/video/{camera}")
def video(_p: Viewer, it: PathItem, camera: str) -> Response:
    cam = parse_id(camera)
    vids = item_videos(it)
    if cam >= len(vids):
        raise HTTPException(404, "not found")
    return FileResponse(vids[cam].path, media_type="video/mp4",
                        headers={"Cache-Control": "private, max-age=3600"})
