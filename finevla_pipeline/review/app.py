"""The review web app: server-rendered pages (Jinja2) plus a small JSON API.

Every route except ``GET/POST /login`` needs a session cookie or a bearer token; every
cookie-authenticated POST needs the session's CSRF token. Path and query parameters are
parsed strictly (ids match ``[0-9]{1,12}``, sources and statuses come from fixed sets):
anything else is a 404 before any file or row is read. Videos are served by
``(item id, camera number)``.

:func:`create_app` only wires things together: the pages router
(:mod:`~finevla_pipeline.review.pages`), the API router (:mod:`~finevla_pipeline.review.api`),
their dependencies (:mod:`~finevla_pipeline.review.deps`: principal, item, capped bodies),
the security headers and the error pages.
"""

from __future__ import annotations

import html
import secrets
from pathlib import Path
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import HTMLResponse, JSONResponse, RedirectResponse, Response
from fastapi.templating import Jinja2Templates
from starlette.exceptions import HTTPException as StarletteHTTPException

from finevla_pipeline.review import api, pages, security
from finevla_pipeline.review.deps import SESSION_COOKIE, NotAuthenticated
from finevla_pipeline.review.store import ReviewStore
from finevla_pipeline.review.views import STATUSES, fmt_time, item_json

TEMPLATES = Path(__file__).resolve().parent / "templates"
__all__ = ["SESSION_COOKIE", "STATUSES", "create_app", "fmt_time", "item_json", "route_table"]
CSP = ("default-src 'self'; script-src 'nonce-{nonce}'; style-src 'self' 'unsafe-inline'; "
       "img-src 'self' data:; media-src 'self'; frame-ancestors 'none'; form-action 'self'; "
       "base-uri 'none'")


async def _unauth(request: Request, exc: Exception) -> Response:
    assert isinstance(exc, NotAuthenticated)
    if exc.api:
        return JSONResponse({"detail": "authentication required"}, status_code=401,
                            headers={"WWW-Authenticate": "Bearer"})
    return RedirectResponse("/login", status_code=303)


async def _http(request: Request, exc: Exception) -> Response:
    assert isinstance(exc, StarletteHTTPException)
    if request.url.path.startswith("/api/") or exc.status_code == 404:
        return JSONResponse({"detail": exc.detail}, status_code=exc.status_code)
    return HTMLResponse(f"<h1>{exc.status_code}</h1><p>{html.escape(str(exc.detail))}</p>",
                        status_code=exc.status_code)


async def _invalid(request: Request, exc: Exception) -> Response:
    return JSONResponse({"detail": "invalid request parameters"}, status_code=422)


async def _headers(request: Request, call_next: Any) -> Response:
    request.state.nonce = secrets.token_urlsafe(16)
    resp = await call_next(request)
    resp.headers["X-Content-Type-Options"] = "nosniff"
    resp.headers["X-Frame-Options"] = "DENY"
    resp.headers["Referrer-Policy"] = "same-origin"
    resp.headers["Cache-Control"] = resp.headers.get("Cache-Control", "no-store")
    resp.headers["Content-Security-Policy"] = CSP.format(nonce=request.state.nonce)
    return resp


def route_table(app: FastAPI) -> list[tuple[str, str]]:
    """``(method, path)`` of every route, those of included routers too."""
    out = []
    for r in app.routes:
        for route in getattr(getattr(r, "original_router", None), "routes", [r]):
            out += [(m, route.path) for m in sorted(getattr(route, "methods", None) or ())]
    return out


def create_app(store: ReviewStore, *, cookie_secure: bool = False) -> FastAPI:
    app = FastAPI(title="FineVLA review", docs_url=None, redoc_url=None, openapi_url=None)
    app.state.store = store
    app.state.templates = Jinja2Templates(directory=str(TEMPLATES))
    app.state.login_csrf = security.LoginCsrf(
        store.setting("secret", lambda: secrets.token_urlsafe(48)))
    app.state.cookie_secure = cookie_secure
    app.add_exception_handler(NotAuthenticated, _unauth)
    app.add_exception_handler(StarletteHTTPException, _http)
    app.add_exception_handler(RequestValidationError, _invalid)
    app.middleware("http")(_headers)
    app.include_router(pages.router)
    app.include_router(api.router)
    return app
