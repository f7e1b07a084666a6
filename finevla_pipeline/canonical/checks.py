"""Invariants of the canonical tables (run as Dagster asset checks on canonical_episodes).

Each function returns ``(passed, metadata)``; the metadata names the offending episodes.
"""

from __future__ import annotations

import numpy as np
import polars as pl

from finevla_pipeline.config import FieldMap


def _bad_ids(df: pl.DataFrame, mask: np.ndarray, limit: int = 10) -> list[str]:
    return sorted(set(df["episode_id"].filter(pl.Series(mask)).to_list()))[:limit]


def unit_quaternions(frames: pl.DataFrame, field_map: FieldMap, tol: float = 1e-6
                     ) -> tuple[bool, dict]:
    """Every EEF quaternion (columns 3:7 of eef slices) has unit norm and w >= 0."""
    worst, bad_ids, n_bad = 0.0, [], 0
    for sl in field_map.slices:
        if sl.kind != "eef":
            continue
        for role in ("state", "action"):
            col = f"{role}.{sl.name}"
            if col not in frames.columns or frames.height == 0:
                continue
            q = frames[col].to_numpy()[:, 3:7]
            err = np.abs(np.linalg.norm(q, axis=1) - 1.0)
            bad = (err > tol) | (q[:, 3] < -tol) | ~np.isfinite(err)
            worst = max(worst, float(np.nanmax(err)) if err.size else 0.0)
            n_bad += int(bad.sum())
            bad_ids += _bad_ids(frames, bad)
    return n_bad == 0, {"bad_frames": n_bad, "max_norm_error": worst,
                        "bad_episodes": sorted(set(bad_ids))[:10]}


def all_finite(frames: pl.DataFrame) -> tuple[bool, dict]:
    """No NaN/inf in any state/action column or the timestamps."""
    n_bad, ids = 0, []
    for col in frames.columns:
        if not (col.startswith(("state.", "action.")) or col == "timestamp"):
            continue
        if frames.height == 0:
            continue
        arr = frames[col].to_numpy()
        bad = ~np.isfinite(arr.reshape(len(arr), -1)).all(axis=1)
        n_bad += int(bad.sum())
        ids += _bad_ids(frames, bad)
    return n_bad == 0, {"bad_frames": n_bad, "bad_episodes": sorted(set(ids))[:10]}


def episodes_complete(index: pl.DataFrame, episodes: pl.DataFrame, frames: pl.DataFrame
                      ) -> tuple[bool, dict]:
    """Every raw episode is in episodes.parquet exactly once; rejected ones have a reason;
    frames.parquet holds exactly the kept episodes."""
    raw = set(index["episode_id"].to_list())
    counts = episodes.group_by("episode_id").len()
    dup = sorted(counts.filter(pl.col("len") > 1)["episode_id"].to_list())
    got = set(episodes["episode_id"].to_list())
    no_reason = episodes.filter(~pl.col("kept") & pl.col("reason").is_null())["episode_id"]
    kept = set(episodes.filter(pl.col("kept"))["episode_id"].to_list())
    in_frames = set(frames["episode_id"].unique().to_list()) if frames.height else set()
    meta = {"missing": sorted(raw - got)[:10], "extra": sorted(got - raw)[:10],
            "duplicated": dup[:10], "rejected_without_reason": no_reason.to_list()[:10],
            "frames_mismatch": sorted(kept ^ in_frames)[:10]}
    return not any(meta.values()), meta


def frames_ordered(episodes: pl.DataFrame, frames: pl.DataFrame) -> tuple[bool, dict]:
    """Per kept episode: as many frames as its length, frame_index 0..length-1 in order and
    strictly increasing timestamps (a repeated episode_index interleaves two episodes)."""
    if frames.height == 0:
        return True, {"bad_episodes": [], "bad_frames": 0}
    per = frames.group_by("episode_id", maintain_order=True).agg(
        n=pl.len(),
        index_ok=(pl.col("frame_index") == pl.int_range(pl.len())).all(),
        time_ok=(pl.col("timestamp").diff().drop_nulls() > 0).all())
    per = per.join(episodes.select("episode_id", "length"), on="episode_id", how="left")
    bad = per.filter((pl.col("n") != pl.col("length")) | ~pl.col("index_ok")
                     | ~pl.col("time_ok").fill_null(True))
    return bad.height == 0, {"bad_episodes": sorted(bad["episode_id"].to_list())[:10],
                             "bad_frames": int(bad["n"].sum() or 0)}
