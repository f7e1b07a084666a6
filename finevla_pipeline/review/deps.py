"""FastAPI dependencies of the review app: the store, the principal, the item, bodies.

Path parameters are parsed strictly (ids match ``[0-9]{1,12}``: no signs, no spaces, no
fullwidth or Arabic-Indic digits), anything else is a 404 before any row or file is read.
Bodies are read with a cap (:data:`MAX_BODY_BYTES`, 413 above it) before they are parsed;
JSON nested too deeply to parse is a 422. Handlers are plain ``def`` (FastAPI runs them in
its thread pool), so argon2, database and edit-distance work never blocks the event loop;
only the body reads below are ``async``.
"""

from __future__ import annotations

import json
import re
from typing import Annotated, Any

from fastapi import Depends, HTTPException, Request
from starlette.datastructures import FormData

from finevla_pipeline.review import security
from finevla_pipeline.review.store import Item, ReviewStore

SESSION_COOKIE = "finevla_session"
MAX_BODY_BYTES = 256 * 1024  # a decision with 64 steps of 2,000 characters fits
_ID = re.compile(r"[0-9]{1,12}")
_VERSION = re.compile(r"[0-9]{1,19}")
MAX_VERSION = 2**63 - 1  # SQLite's INTEGER


class NotAuthenticated(Exception):
    def __init__(self, api: bool):
        self.api = api


def parse_id(value: str | None) -> int:
    """``[0-9]{1,12}`` or a 404."""
    if value is None or not _ID.fullmatch(value):
        raise HTTPException(404, "not found")
    return int(value)


def parse_version(value: str) -> int:
    """A form's version field: ASCII digits up to 2^63 - 1, or a 422."""
    if not _VERSION.fullmatch(value) or int(value) > MAX_VERSION:
        raise HTTPException(422, f"version: expected an integer 0..{MAX_VERSION}")
    return int(value)


def get_store(request: Request) -> ReviewStore:
    return request.app.state.store


Store = Annotated[ReviewStore, Depends(get_store)]


def _principal(request: Request, api: bool) -> security.Principal:
    store = get_store(request)
    auth = request.headers.get("authorization", "")
    if auth.lower().startswith("bearer "):
        p = security.principal_from_token(store, auth[7:].strip())
    else:
        p = security.principal_from_session(store, request.cookies.get(SESSION_COOKIE))
    if p is None:
        raise NotAuthenticated(api)
    return p


def api_principal(request: Request) -> security.Principal:
    """The caller of a JSON route (bearer token or session cookie), or a 401."""
    return _principal(request, api=True)


def page_principal(request: Request) -> security.Principal:
    """The signed-in user of a page, or a redirect to /login."""
    return _principal(request, api=False)


def check_csrf(p: security.Principal, given: str | None) -> None:
    if p.csrf_token is None:  # bearer client: no ambient credentials to forge
        return
    if not security.csrf_ok(p.csrf_token, given):
        raise HTTPException(403, "missing or wrong CSRF token")


def api_writer(request: Request, p: Annotated[security.Principal, Depends(api_principal)]
               ) -> security.Principal:
    """The caller of a state-changing JSON route, its ``X-CSRF-Token`` checked."""
    check_csrf(p, request.headers.get("x-csrf-token"))
    return p


def path_item(item_id: str, request: Request) -> Item:
    """The item named by the path, or a 404."""
    it = get_store(request).item(parse_id(item_id))
    if it is None:
        raise HTTPException(404, "not found")
    return it


async def capped_body(request: Request) -> bytes:
    """The request body, refused with 413 past :data:`MAX_BODY_BYTES` (read no further)."""
    declared = request.headers.get("content-length", "")
    if declared.isascii() and declared.isdigit() and int(declared) > MAX_BODY_BYTES:
        raise HTTPException(413, f"request body over {MAX_BODY_BYTES} bytes")
    chunks, size = [], 0
    async for chunk in request.stream():
        size += len(chunk)
        if size > MAX_BODY_BYTES:
            raise HTTPException(413, f"request body over {MAX_BODY_BYTES} bytes")
        chunks.append(chunk)
    body = b"".join(chunks)
    request._body = body  # lets request.form() parse the bytes read here
    return body


Body = Annotated[bytes, Depends(capped_body)]


async def json_body(body: Body) -> Any:
    try:
        return json.loads(body)
    except RecursionError:
        raise HTTPException(422, "JSON body nested too deeply") from None
    except (ValueError, UnicodeDecodeError):
        raise HTTPException(400, "expected a JSON body") from None


async def form_body(request: Request, _body: Body) -> FormData:
    return await request.form()


Form = Annotated[FormData, Depends(form_body)]


def form_str(form: FormData, key: str) -> str:
    v = form.get(key)
    return v if isinstance(v, str) else ""


def form_writer(p: Annotated[security.Principal, Depends(page_principal)], form: Form
                ) -> tuple[security.Principal, FormData]:
    """The signed-in user and the form of a browser POST, its CSRF token checked."""
    check_csrf(p, form_str(form, "csrf_token"))
    return p, form
