"""What the review pages and the API show of an item (shared by both routers)."""

from __future__ import annotations

import datetime as dt
from typing import Any

from fastapi import HTTPException

from finevla_pipeline.review.media import item_videos
from finevla_pipeline.review.store import Item

STATUSES = ("pending", "approved", "rejected")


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


def lease_message(it: Item, me: str, now: dt.datetime) -> str:
    """Who else holds an unexpired lease on ``it`` (empty when nobody or ``me``)."""
    if it.status != "pending" or it.lease_owner in (None, me):
        return ""
    if it.lease_expires is not None and it.lease_expires < now:
        return ""
    until = f" until {it.lease_expires:%H:%M:%S} UTC" if it.lease_expires else ""
    return f"leased by {it.lease_owner}{until}"


def fmt_time(t: dt.datetime | None) -> str:
    return f"{t:%Y-%m-%d %H:%M:%S} UTC" if t else ""


def source_filter(store: Any, source: str | None) -> str | None:
    """A ``?source=`` of a source in the store, else a 404 (never used as a path)."""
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
