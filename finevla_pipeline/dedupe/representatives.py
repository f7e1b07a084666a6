"""Representatives per cluster (SPEC §4) and the member table of one task.

Representatives prefer distinct full signal facts within the rank order when given them
(``rep_keys``; :func:`diverse_first`).

Quality in [0, 1] = mean of video integrity (1 for an intact video, scaled by
``1 − black_fraction``; 0 for a failed check) and action smoothness
``1 / (1 + jerk / median_jerk_of_task)`` (mean squared jerk, normalised per task; a missing
figure counts 0.5). Members are ranked by
``score = 0.5 · d_medoid / max_d_medoid_in_cluster + 0.5 · (1 − quality)`` (lower first,
ties by episode order); the first 1 (singleton), 2 (size < ``large_from``) or 3 are the
representatives. Every member row records its distance to its medoid and to each
representative, the nearest representative, and the cluster radius (largest member
distance to its nearest representative), which later stages use to propagate FG
instructions from representatives to members.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import polars as pl

from finevla_pipeline.dedupe.cluster import Clustering, medoid

GOOD_VIDEO = ("ok", "none", "skipped")  # skipped: a `video: none` source

MEMBER_SCHEMA: dict[str, Any] = {
    "episode_id": pl.String, "episode_index": pl.Int64, "task": pl.String,
    "task_id": pl.String, "cluster": pl.String, "cluster_index": pl.Int64,
    "cluster_size": pl.Int64, "k": pl.Int64, "medoid_episode_id": pl.String,
    "medoid_distance": pl.Float64, "quality": pl.Float64, "rank": pl.Int64,
    "is_representative": pl.Boolean, "rep_episode_ids": pl.List(pl.String),
    "rep_distances": pl.List(pl.Float64), "nearest_rep_id": pl.String,
    "dist_to_rep": pl.Float64, "radius": pl.Float64,
    "facts": pl.String,  # the signal-facts key the cluster was split by (null: none)
}


def n_representatives(size: int, large_from: int = 10) -> int:
    if size <= 1:
        return 1
    return 2 if size < large_from else 3


def quality_scores(rows: list[dict[str, Any]]) -> np.ndarray:
    """Per-episode quality from ``video_status``, ``black_fraction``, ``mean_sq_jerk``."""
    jerks = np.asarray([r.get("mean_sq_jerk") for r in rows], dtype=float)
    finite = jerks[np.isfinite(jerks) & (jerks > 0)]
    med = float(np.median(finite)) if finite.size else 1.0
    out = []
    for r, j in zip(rows, jerks, strict=True):
        status = r.get("video_status")
        video = 1.0 if status is None or status in GOOD_VIDEO else 0.0
        video *= 1.0 - float(r.get("black_fraction") or 0.0)
        smooth = 0.5 if not np.isfinite(j) else 1.0 / (1.0 + max(j, 0.0) / med)
        out.append(0.5 * video + 0.5 * smooth)
    return np.asarray(out, np.float64)


def episode_index_of(eid: str) -> int:
    tail = eid.rpartition("/")[2]
    return int(tail) if tail.isdigit() else -1


def diverse_first(order: np.ndarray, n: int, keys: list | None) -> np.ndarray:
    """``order`` with the representatives first: the best-ranked member of each distinct
    ``keys`` value in rank order until there are ``n``, topped up by rank; the rest keep
    their order. Without keys: ``order`` unchanged (the first ``n`` by rank)."""
    if keys is None:
        return order
    picked: list[int] = []
    seen: set = set()
    for m in order.tolist():
        if len(picked) < n and keys[m] not in seen:
            picked.append(m)
            seen.add(keys[m])
    picked += [m for m in order.tolist() if m not in picked][:n - len(picked)]
    picked_set = set(picked)
    chosen = [m for m in order.tolist() if m in picked_set]
    return np.asarray(chosen + [m for m in order.tolist() if m not in picked_set], np.int64)


def member_table(task: str, task_id: str, episode_ids: list[str], M: np.ndarray,
                 clustering: Clustering, quality: np.ndarray, large_from: int = 10,
                 fact_keys: list[str | None] | None = None,
                 rep_keys: list | None = None) -> pl.DataFrame:
    """One row per member of the task's clusters (see MEMBER_SCHEMA). With ``rep_keys``
    (one per member: the full signal facts, carry side included), a cluster's
    representatives cover as many distinct keys as their number allows, so the facts gate
    finds an agreeing representative for more members (see :func:`diverse_first`)."""
    rows: list[dict[str, Any]] = []
    for c in range(clustering.k):
        members = np.flatnonzero(clustering.labels == c)
        med = medoid(M, members)
        dmed = M[med, members]
        scale = float(dmed.max()) or 1.0
        score = 0.5 * dmed / scale + 0.5 * (1.0 - quality[members])
        n_rep = n_representatives(len(members), large_from)
        order = diverse_first(members[np.lexsort((members, score))], n_rep, rep_keys)
        reps = order[:n_rep]
        rep_set = set(reps.tolist())
        rank = {int(m): r for r, m in enumerate(order)}
        near = {int(m): int(reps[int(np.argmin(M[m, reps]))]) for m in members}
        radius = max(float(M[m, near[int(m)]]) for m in members)
        for m in members:
            m = int(m)
            rows.append({
                "episode_id": episode_ids[m], "episode_index": episode_index_of(episode_ids[m]),
                "task": task, "task_id": task_id, "cluster": f"{task_id}/{c}",
                "cluster_index": c, "cluster_size": len(members), "k": clustering.k,
                "medoid_episode_id": episode_ids[med], "medoid_distance": float(M[m, med]),
                "quality": float(quality[m]), "rank": rank[m],
                "is_representative": m in rep_set,
                "rep_episode_ids": [episode_ids[r] for r in reps],
                "rep_distances": [float(M[m, r]) for r in reps],
                "nearest_rep_id": episode_ids[near[m]], "dist_to_rep": float(M[m, near[m]]),
                "radius": radius, "facts": fact_keys[m] if fact_keys else None,
            })
    df = pl.DataFrame(rows, schema=MEMBER_SCHEMA)
    return df.sort("cluster_index", "rank")
