"""The verified table of one source: approved records, plus their propagation to clusters.

A verified representative's final steps also label every member of its cluster whose DTW
distance to the representative is at most the maximum distance
(``SourceConfig.propagate_max_distance``; when unset, the cluster's own radius from the
clusters table if it has one, else every member). Propagated rows carry
``provenance="propagated"``, the representative's episode id, the distance and the maximum
used. Members further away, and members a reviewer decided on themselves, are not labelled
by propagation (a member's own approval is a ``verified`` row).
"""

from __future__ import annotations

import datetime as dt
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import polars as pl

from finevla_pipeline.review.dimensions import DIMENSION_KEYS
from finevla_pipeline.review.store import Item

DISTANCE_COLUMNS = ("dist_to_rep", "dtw_to_rep", "distance_to_rep", "rep_distance",
                    "dtw_distance", "distance")
RADIUS_COLUMNS = ("radius", "cluster_radius")

VERIFIED_SCHEMA: dict[str, Any] = {
    "episode_id": pl.String, "source": pl.String, "episode_index": pl.Int64,
    "task": pl.String, "steps_json": pl.String, "n_steps": pl.Int64,
    "verdicts_json": pl.String,
    **{f"verdict_{k}": pl.String for k in DIMENSION_KEYS},
    "decision": pl.String, "reviewer": pl.String, "verified_at": pl.Datetime("us", "UTC"),
    "edit_distance": pl.Int64, "note": pl.String, "provenance": pl.String,
    "representative_episode_id": pl.String, "dtw_distance": pl.Float64,
    "max_distance": pl.Float64, "cluster": pl.String, "item_id": pl.Int64,
    "item_version": pl.Int64, "draft_hash": pl.String,
}


def verified_row(it: Item) -> dict[str, Any]:
    steps = it.final_steps or {}
    verdicts = it.verdicts
    return {
        "episode_id": it.episode_id, "source": it.source, "episode_index": it.episode_index,
        "task": it.task, "steps_json": json.dumps(steps, ensure_ascii=False),
        "n_steps": len(steps), "verdicts_json": json.dumps(verdicts, sort_keys=True),
        **{f"verdict_{k}": verdicts.get(k) for k in DIMENSION_KEYS},
        "decision": it.decision, "reviewer": it.reviewer,
        "verified_at": it.decided_at.replace(tzinfo=dt.UTC) if it.decided_at else None,
        "edit_distance": it.edit_distance, "note": it.note,
        "provenance": "verified", "representative_episode_id": it.episode_id,
        "dtw_distance": 0.0 if it.is_representative else None, "max_distance": None,
        "cluster": it.cluster, "item_id": it.id, "item_version": it.version,
        "draft_hash": it.draft_hash,
    }


def _first(df: pl.DataFrame, names: Sequence[str]) -> str | None:
    return next((n for n in names if n in df.columns), None)


def propagate(rows: list[dict[str, Any]], clusters: pl.DataFrame | None,
              decided_episodes: set[str], max_distance: float | None) -> list[dict[str, Any]]:
    """Propagated rows for members of clusters whose representative is verified."""
    if clusters is None or clusters.height == 0 or "cluster" not in clusters.columns:
        return []
    c_dist, c_rad = _first(clusters, DISTANCE_COLUMNS), _first(clusters, RADIUS_COLUMNS)
    c_rep = "is_representative" if "is_representative" in clusters.columns else None
    if c_dist is None or c_rep is None:
        raise ValueError(f"clusters table needs is_representative and a distance column "
                         f"(one of {DISTANCE_COLUMNS}); has {clusters.columns}")
    cl = clusters.with_columns(pl.col("cluster").cast(pl.String))
    reps = {str(r["cluster"]): r["episode_id"] for r in
            cl.filter(pl.col(c_rep)).select("cluster", "episode_id").iter_rows(named=True)}
    by_episode = {r["episode_id"]: r for r in rows}
    per_rep = "rep_episode_ids" in cl.columns and "rep_distances" in cl.columns
    out = []
    for m in cl.filter(~pl.col(c_rep)).iter_rows(named=True):
        if m["episode_id"] in decided_episodes:
            continue
        if per_rep:
            # the nearest *verified* representative of the member's cluster, with its distance
            pairs = sorted(zip(m["rep_distances"] or [], m["rep_episode_ids"] or [],
                               strict=False))
            hit = next(((d, by_episode[e]) for d, e in pairs if e in by_episode), None)
            if hit is None:
                continue
            dist, rep_row = hit
        else:
            rep_row = by_episode.get(reps.get(m["cluster"], ""))
            if rep_row is None:
                continue
            dist = m[c_dist]
        limit = max_distance
        if limit is None and c_rad is not None and m[c_rad] is not None:
            limit = float(m[c_rad])
        if dist is None or (limit is not None and float(dist) > limit):
            continue
        out.append({**rep_row, "episode_id": m["episode_id"],
                    "episode_index": int(m.get("episode_index")
                                         if m.get("episode_index") is not None
                                         else str(m["episode_id"]).rsplit("/", 1)[-1]),
                    "task": m.get("task") or rep_row["task"], "provenance": "propagated",
                    "representative_episode_id": rep_row["episode_id"],
                    "dtw_distance": float(dist), "max_distance": limit,
                    "edit_distance": None, "note": None})
    return out


def verified_table(approved: list[Item], decided_episodes: set[str],
                   clusters_path: Path | None, max_distance: float | None) -> pl.DataFrame:
    rows = [verified_row(it) for it in approved]
    clusters = pl.read_parquet(clusters_path) if clusters_path and clusters_path.is_file() \
        else None
    rows += propagate(rows, clusters, decided_episodes, max_distance)
    df = pl.DataFrame(rows, schema=VERIFIED_SCHEMA) if rows else pl.DataFrame(
        schema=VERIFIED_SCHEMA)
    return df.sort("episode_index")
