"""Idempotent import of annotation drafts (``drafts/<source>.parquet``) into the store.

Re-importing never duplicates an item (one per ``(source, episode_id)``) and never touches a
decided item. A pending item whose draft changed gets the new draft and a new version (an
open editor then sees a conflict instead of saving over the new draft).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import polars as pl
from sqlalchemy import select, update

from finevla_pipeline.review.store import Item, ReviewStore, utcnow
from finevla_pipeline.review.textdiff import normalize_steps
from finevla_pipeline.storage import DataRoot, content_hash


@dataclass
class ImportReport:
    source: str
    inserted: int = 0
    updated: int = 0
    unchanged: int = 0
    kept_verdict: int = 0
    skipped_failed: int = 0
    problems: list[str] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        return {k: v for k, v in self.__dict__.items()}


def _col(df: pl.DataFrame, *names: str) -> str | None:
    for n in names:
        if n in df.columns:
            return n
    return None


def _json_obj(v: Any) -> Any:
    if v is None:
        return None
    if isinstance(v, str):
        return json.loads(v) if v.strip() else None
    return v


def _by_episode(path: Path, entry: Callable[[pl.DataFrame], Callable[[dict], dict]]
                ) -> dict[str, dict[str, Any]]:
    """episode_id -> ``entry(table)(row)`` for every row of the parquet at ``path`` ({} if
    there is no such file)."""
    if not path.is_file():
        return {}
    df = pl.read_parquet(path)
    row_entry = entry(df)
    return {str(row["episode_id"]): row_entry(row) for row in df.iter_rows(named=True)}


def _cluster_entry(df: pl.DataFrame) -> Callable[[dict], dict]:
    c_cluster = _col(df, "cluster", "cluster_id")
    c_size = _col(df, "cluster_size", "size")
    c_rep = _col(df, "is_representative", "representative")
    return lambda row: {
        "cluster": None if c_cluster is None or row[c_cluster] is None else str(row[c_cluster]),
        "cluster_size": int(row[c_size]) if c_size and row[c_size] is not None else 1,
        "is_representative": bool(row[c_rep]) if c_rep else True,
    }


def _raw_entry(df: pl.DataFrame) -> Callable[[dict], dict]:
    return lambda row: {
        "dataset_dir": row.get("dataset_dir"),
        "cameras": list(row.get("cameras") or []),
        "task": row.get("task") or "",
        "episode_index": row.get("episode_index"),
    }


def cluster_info(root: DataRoot, source: str) -> dict[str, dict[str, Any]]:
    """episode_id -> {cluster, cluster_size, is_representative} from clusters/<source>.parquet."""
    return _by_episode(root.clusters(source), _cluster_entry)


def raw_info(root: DataRoot, source: str) -> dict[str, dict[str, Any]]:
    """episode_id -> {dataset_dir, cameras, task, episode_index} from raw/<source>/index.parquet."""
    return _by_episode(root.raw_index(source), _raw_entry)


CONTEXT_FIELDS = ("cluster", "cluster_size", "is_representative", "dataset_dir", "cameras_json",
                  "task")
DRAFT_FIELDS = ("draft_steps_json", "draft_slots_json", "draft_hash", "annotator", "model",
                "prompt_version")


def _update_pending(s: Any, item_id: int, version: int, draft_hash: str,
                    fields: dict[str, Any], rep: ImportReport) -> None:
    """Refresh a pending item with one conditional UPDATE (``WHERE status = 'pending' AND
    version = <the version read>``), so a verdict saved while the import runs is never
    overwritten: that item counts as ``kept_verdict``."""
    values = {k: fields[k] for k in CONTEXT_FIELDS}
    changed = draft_hash != fields["draft_hash"]
    if changed:
        values.update({k: fields[k] for k in DRAFT_FIELDS},
                      version=Item.version + 1, imported_at=utcnow())
    res = s.execute(update(Item).where(Item.id == item_id, Item.status == "pending",
                                       Item.version == version).values(**values))
    if res.rowcount != 1:
        rep.kept_verdict += 1  # decided (or re-versioned) since it was read: leave it
    elif changed:
        rep.updated += 1
    else:
        rep.unchanged += 1


def import_drafts(store: ReviewStore, root: DataRoot, source: str,
                  drafts_path: Path | None = None) -> ImportReport:
    path = drafts_path or root.drafts(source)
    rep = ImportReport(source)
    if not path.is_file():
        rep.problems.append(f"{path}: no drafts table")
        return rep
    drafts = pl.read_parquet(path)
    clusters, raw = cluster_info(root, source), raw_info(root, source)
    c_status = _col(drafts, "status")
    with store.session() as s:
        existing = {eid: (iid, status, version, dh) for eid, iid, status, version, dh in s.execute(
            select(Item.episode_id, Item.id, Item.status, Item.version, Item.draft_hash)
            .where(Item.source == source))}
        for row in drafts.iter_rows(named=True):
            eid = str(row["episode_id"])
            if c_status and row[c_status] != "ok":
                rep.skipped_failed += 1
                continue
            try:
                fields = _item_fields(source, eid, row, clusters.get(eid, {}), raw.get(eid, {}))
            except (ValueError, TypeError) as err:
                rep.problems.append(f"{path}: episode {eid}: {err}")
                continue
            known = existing.get(eid)
            if known is None:
                s.add(Item(**fields))
                existing[eid] = (None, "pending", 1, fields["draft_hash"])
                rep.inserted += 1
                continue
            item_id, status, version, draft_hash = known
            if item_id is None:  # the same episode twice in one drafts table
                rep.problems.append(f"{path}: episode {eid}: repeated row, first one kept")
                continue
            if status != "pending":
                rep.kept_verdict += 1
                continue
            _update_pending(s, item_id, version, draft_hash, fields, rep)
        store.audit(s, "importer", "import", source=source, file=str(path), **{
            k: v for k, v in rep.as_dict().items() if k not in ("source", "problems")})
        s.commit()
    return rep


def _item_fields(source: str, eid: str, row: dict[str, Any], cl: dict[str, Any],
                 raw: dict[str, Any]) -> dict[str, Any]:
    steps_obj = _json_obj(row.get("steps_json"))
    if not isinstance(steps_obj, dict) or not steps_obj:
        raise ValueError(f"steps_json: expected {{\"Step1\": ...}}, got {row.get('steps_json')!r}")
    steps = normalize_steps(steps_obj)
    slots = _json_obj(row.get("slots_json"))
    ep_index = row.get("episode_index", raw.get("episode_index"))
    if ep_index is None:
        ep_index = int(eid.rsplit("/", 1)[-1])
    return {
        "source": source, "episode_id": eid, "episode_index": int(ep_index),
        "task": str(row.get("task") or raw.get("task") or ""),
        "cluster": cl.get("cluster"), "cluster_size": int(cl.get("cluster_size", 1)),
        "is_representative": bool(cl.get("is_representative", True)),
        "dataset_dir": raw.get("dataset_dir"),
        "cameras_json": json.dumps(raw.get("cameras", [])),
        "draft_steps_json": json.dumps(steps),
        "draft_slots_json": None if slots is None else json.dumps(slots, sort_keys=True),
        "draft_hash": content_hash(steps, slots),
        "annotator": row.get("annotator"), "model": row.get("model"),
        "prompt_version": None if row.get("prompt_version") is None
        else str(row.get("prompt_version")),
    }
