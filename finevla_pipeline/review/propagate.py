"""The verified table of one source: approved records, plus their propagation to clusters.

A verified representative's final steps label a member of its cluster only when

1. its DTW distance to the representative is at most the maximum distance
   (``SourceConfig.propagate_max_distance``; when unset, the cluster's own radius from the
   clusters table if it has one, else every member), and
2. the **facts gate** lets it through (:mod:`.gate`): the member's own signal facts (the
   signal annotator run on its canonical frames) agree with the representative's and with
   what the label's words name, on every factor an instruction can name (target object and
   colour, arm, approach, rotation, tilt / final pose, stacking base, zone, retry).

Propagated rows carry ``provenance="propagated"``, the representative's episode id, the
distance, the maximum used and ``propagation_reason`` (the factors that agreed). A member
the gate stops is returned as *refused* with the reason: it becomes a review item of its
own (:func:`.gate.queue_members`). Members a reviewer decided on themselves are not
labelled by propagation (a member's own approval is a ``verified`` row).
"""

from __future__ import annotations

import datetime as dt
import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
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
    "max_distance": pl.Float64, "propagation_reason": pl.String, "cluster": pl.String,
    "item_id": pl.Int64,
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
        "propagation_reason": None, "cluster": it.cluster, "item_id": it.id, "item_version": it.version,
        "draft_hash": it.draft_hash,
    }


def _first(df: pl.DataFrame, names: Sequence[str]) -> str | None:
    return next((n for n in names if n in df.columns), None)


@dataclass(frozen=True)
class GateResult:
    allowed: bool
    reason: str


# (representative's verified row, member episode id) -> may the label go to the member?
Gate = Callable[[dict[str, Any], str], GateResult]


@dataclass
class Propagation:
    rows: list[dict[str, Any]] = field(default_factory=list)
    refused: list[dict[str, Any]] = field(default_factory=list)  # episode_id, rep, reason


def _candidates(rows: list[dict[str, Any]], clusters: pl.DataFrame, decided: set[str],
                max_distance: float | None):
    """(member row, representative row, distance, limit) for every member within reach."""
    c_dist, c_rad = _first(clusters, DISTANCE_COLUMNS), _first(clusters, RADIUS_COLUMNS)
    if c_dist is None or "is_representative" not in clusters.columns:
        raise ValueError(f"clusters table needs is_representative and a distance column "
                         f"(one of {DISTANCE_COLUMNS}); has {clusters.columns}")
    cl = clusters.with_columns(pl.col("cluster").cast(pl.String))
    reps = {str(r["cluster"]): r["episode_id"] for r in
            cl.filter(pl.col("is_representative")).select("cluster", "episode_id")
            .iter_rows(named=True)}
    by_episode = {r["episode_id"]: r for r in rows}
    per_rep = "rep_episode_ids" in cl.columns and "rep_distances" in cl.columns
    for m in cl.filter(~pl.col("is_representative")).iter_rows(named=True):
        if m["episode_id"] in decided:
            continue
        if per_rep:  # the nearest *verified* representative of the cluster, its distance
            pairs = sorted(zip(m["rep_distances"] or [], m["rep_episode_ids"] or [],
                               strict=False))
            hit = next(((d, by_episode[e]) for d, e in pairs if e in by_episode), None)
        else:
            rep = by_episode.get(reps.get(m["cluster"], ""))
            hit = None if rep is None else (m[c_dist], rep)
        if hit is None:
            continue
        limit = max_distance
        if limit is None and c_rad is not None and m[c_rad] is not None:
            limit = float(m[c_rad])
        if hit[0] is None or (limit is not None and float(hit[0]) > limit):
            continue
        yield m, hit[1], float(hit[0]), limit


def propagate(rows: list[dict[str, Any]], clusters: pl.DataFrame | None,
              decided_episodes: set[str], max_distance: float | None, gate: Gate
              ) -> Propagation:
    """Propagated rows for members within reach of a verified representative that the
    facts gate lets through; the others are refused with the gate's reason."""
    out = Propagation()
    if clusters is None or clusters.height == 0 or "cluster" not in clusters.columns:
        return out
    for m, rep_row, dist, limit in _candidates(rows, clusters, decided_episodes, max_distance):
        verdict = gate(rep_row, m["episode_id"])
        if not verdict.allowed:
            out.refused.append({"episode_id": m["episode_id"],
                                "representative_episode_id": rep_row["episode_id"],
                                "dtw_distance": dist, "reason": verdict.reason})
            continue
        idx = m.get("episode_index")
        out.rows.append({**rep_row, "episode_id": m["episode_id"],
                         "episode_index": int(idx if idx is not None
                                              else str(m["episode_id"]).rsplit("/", 1)[-1]),
                         "task": m.get("task") or rep_row["task"], "provenance": "propagated",
                         "representative_episode_id": rep_row["episode_id"],
                         "dtw_distance": dist, "max_distance": limit,
                         "propagation_reason": verdict.reason, "edit_distance": None,
                         "note": None})
    return out


def verified_table(approved: list[Item], decided_episodes: set[str],
                   clusters_path: Path | None, max_distance: float | None, gate: Gate
                   ) -> tuple[pl.DataFrame, list[dict[str, Any]]]:
    """The verified table and the members the gate refused."""
    rows = [verified_row(it) for it in approved]
    clusters = pl.read_parquet(clusters_path) if clusters_path and clusters_path.is_file() \
        else None
    prop = propagate(rows, clusters, decided_episodes, max_distance, gate)
    rows += prop.rows
    df = pl.DataFrame(rows, schema=VERIFIED_SCHEMA) if rows else pl.DataFrame(
        schema=VERIFIED_SCHEMA)
    return df.sort("episode_index"), prop.refused
