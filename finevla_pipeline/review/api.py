"""The review app's JSON API (``/api/...``): one router, its principal and item as
dependencies, the decision body as a pydantic model (anything else is a 422)."""

from __future__ import annotations

import json
from typing import Annotated, Any

from fastapi import APIRouter, Depends, HTTPException
from fastapi.responses import JSONResponse, Response
from pydantic import BaseModel, ConfigDict, Field, StrictInt, StrictStr, ValidationError

from finevla_pipeline.review import security
from finevla_pipeline.review.deps import (
    MAX_VERSION,
    Store,
    api_principal,
    api_writer,
    json_body,
    path_item,
)
from finevla_pipeline.review.dimensions import VerdictError
from finevla_pipeline.review.store import MAX_NOTE_CHARS, MAX_STEP_CHARS, MAX_STEPS, Item
from finevla_pipeline.review.views import item_json, source_filter, status_filter

Step = Annotated[StrictStr, Field(max_length=MAX_STEP_CHARS)]
router = APIRouter(prefix="/api")
RANGE_ERRORS = {"less_than_equal", "greater_than_equal", "too_long", "string_too_long"}
Reader = Annotated[security.Principal, Depends(api_principal)]
Writer = Annotated[security.Principal, Depends(api_writer)]
PathItem = Annotated[Item, Depends(path_item)]


class DecisionBody(BaseModel):
    """``POST /api/items/{id}/decision``."""

    model_config = ConfigDict(extra="ignore")
    action: StrictStr = Field(default="", max_length=16)
    version: StrictInt = Field(ge=0, le=MAX_VERSION)
    steps: (Annotated[list[Step], Field(max_length=MAX_STEPS)]
            | Annotated[dict[Annotated[StrictStr, Field(max_length=16)], Step],
                        Field(max_length=MAX_STEPS)] | None) = None
    verdicts: dict[Annotated[StrictStr, Field(max_length=64)],
                   Annotated[StrictStr, Field(max_length=8)]] | None = None
    note: StrictStr | None = Field(default="", max_length=MAX_NOTE_CHARS)


def decision_body(raw: Annotated[Any, Depends(json_body)]) -> DecisionBody:
    try:
        return DecisionBody.model_validate(raw)
    except ValidationError as err:
        first = err.errors()[0]
        where = ".".join(str(x) for x in first["loc"]) or "body"
        # a value out of range or over a cap: 422; a wrong type or shape: 400
        code = 422 if first["type"] in RANGE_ERRORS else 400
        raise HTTPException(code, f"{where}: {first['msg']} (expected {{action, version: int, "
                                  "steps: list|null, verdicts: {dimension: pass|fail|na}, "
                                  "note}})") from None


@router.get("/me")
def me(p: Reader) -> dict[str, Any]:
    return {"name": p.name}


@router.get("/items")
def list_items(_p: Reader, store: Store, source: str | None = None,
               status: str | None = None) -> dict[str, Any]:
    src, st = source_filter(store, source), status_filter(status)
    return {"items": [item_json(it) for it in store.queue(src, st)],
            "progress": store.progress(src)}


@router.get("/items/{item_id}")
def get_one(_p: Reader, it: PathItem) -> dict[str, Any]:
    return item_json(it, videos=True)


@router.get("/items/{item_id}/audit")
def audit(_p: Reader, it: PathItem, store: Store) -> dict[str, Any]:
    return {"entries": [{"id": a.id, "at": a.at.isoformat() + "Z", "actor": a.actor,
                         "action": a.action, "detail": json.loads(a.detail_json)}
                        for a in store.audit_entries(item_id=it.id)]}


@router.post("/items/{item_id}/lease")
def lease(p: Writer, it: PathItem, store: Store) -> Response:
    res = store.acquire_lease(it.id, p.name)
    body = {"ok": res.ok, "message": res.message,
            "item": item_json(res.item) if res.item else None}
    return JSONResponse(body, status_code=200 if res.ok else 409)


@router.post("/items/{item_id}/release")
def release(p: Writer, it: PathItem, store: Store) -> dict[str, Any]:
    store.release_lease(it.id, p.name)
    return {"ok": True}


@router.post("/items/{item_id}/decision")
def decide(p: Writer, it: PathItem, body: Annotated[DecisionBody, Depends(decision_body)],
           store: Store) -> Response:
    try:
        res = store.decide(it.id, p.name, body.action, base_version=body.version,
                           steps=body.steps, verdicts=dict(body.verdicts or {}),
                           note=body.note or "")
    except VerdictError as err:
        return JSONResponse({"ok": False, "error": str(err)}, status_code=422)
    return JSONResponse({"ok": res.ok, "outcome": res.outcome, "message": res.message,
                         "item": item_json(res.item)}, status_code=200 if res.ok else 409)


@router.get("/dashboard")
def dashboard(_p: Reader, store: Store) -> dict[str, Any]:
    return store.dashboard()
