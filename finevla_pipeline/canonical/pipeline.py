"""One source end to end: raw vectors -> canonical frames -> video gate -> two tables.

:func:`canonicalize_source` returns ``(frames_df, episodes_df)`` as described in
docs/ingest.md ("Output layout"). Every raw episode of the index appears exactly once in ``episodes_df``,
kept or rejected with a reason; only kept episodes have rows in ``frames_df``. Output order is
deterministic (sorted by episode_index, then frame_index).

Reasons start with a code (``data_unreadable``, one of
:data:`~finevla_pipeline.canonical.rows.ROW_CODES`, ``canonicalization``, ``non_finite`` or one
of :data:`~finevla_pipeline.canonical.quality.VIDEO_CODES`), followed by a colon and the
detail; ``reason_code`` holds the code alone.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import polars as pl
from tqdm.auto import tqdm

from finevla_pipeline.canonical.canonicalize import (
    CanonicalEpisode,
    CanonicalizationError,
    build_transforms,
    canonicalize_episode,
)
from finevla_pipeline.canonical.quality import (
    VideoCheck,
    VideoReader,
    check_episode_video,
    mean_sq_jerk,
)
from finevla_pipeline.canonical.rows import rows_problem
from finevla_pipeline.config import FieldMap, Thresholds
from finevla_pipeline.sources.lerobot import VIDEO_SKIPPED, DataFileError, LeRobotV3, SourceError

CANONICAL_WIDTH = {"eef": 7}
EPISODE_SCHEMA = {
    "episode_id": pl.String, "episode_index": pl.Int64, "task": pl.String,
    "length": pl.Int64, "fps": pl.Float64, "seconds": pl.Float64, "kept": pl.Boolean,
    "reason": pl.String, "reason_code": pl.String, "video_status": pl.String,
    "video_frames": pl.Int64, "black_fraction": pl.Float64, "mean_sq_jerk": pl.Float64,
    "consistency_dtw": pl.Float64,
}


def frame_schema(field_map: FieldMap) -> dict[str, pl.DataType]:
    """Column -> dtype of frames.parquet for this field map."""
    schema: dict[str, pl.DataType] = {"episode_id": pl.String(), "episode_index": pl.Int64(),
                                      "frame_index": pl.Int64(), "timestamp": pl.Float64()}
    for role in ("state", "action"):
        for sl in field_map.slices:
            ref = getattr(sl, role)
            if ref is not None:
                width = CANONICAL_WIDTH.get(sl.kind, ref.width)
                schema[f"{role}.{sl.name}"] = pl.Array(pl.Float64, width)
    return schema


@dataclass(frozen=True)
class EpisodeResult:
    row: dict
    frames: pl.DataFrame | None


def _frames(ep: CanonicalEpisode, index: int, vectors: dict[str, np.ndarray], fps: float,
            schema: dict[str, pl.DataType]) -> pl.DataFrame:
    n = ep.length
    fi = vectors.get("frame_index")
    ts = vectors.get("timestamp")
    cols: dict[str, pl.Series] = {
        "episode_id": pl.Series([ep.episode_id] * n, dtype=pl.String),
        "episode_index": pl.Series(np.full(n, index, np.int64)),
        "frame_index": pl.Series(np.asarray(fi, np.int64) if fi is not None else np.arange(n)),
        "timestamp": pl.Series(np.asarray(ts, np.float64) if ts is not None
                               else np.arange(n) / fps),
    }
    for name, dtype in schema.items():
        role, _, sl = name.partition(".")
        if role in ("state", "action"):
            arr = getattr(ep, role)[sl]
            cols[name] = pl.Series(name, np.ascontiguousarray(arr, np.float64), dtype=dtype)
    return pl.DataFrame(cols)


def _non_finite(ep: CanonicalEpisode) -> str | None:
    for role in ("state", "action"):
        for name, arr in getattr(ep, role).items():
            if not np.isfinite(arr).all():
                return f"non_finite: canonical {role}.{name} has NaN/inf"
    return None


def _segments(ds: LeRobotV3, meta_row: dict) -> list[tuple[Path, float, float]]:
    ep = int(meta_row["episode_index"])
    for k in ds.video_keys:
        for col in (f"videos/{k}/from_timestamp", f"videos/{k}/to_timestamp"):
            if meta_row.get(col) is None:
                raise SourceError(f"{ds.dir / 'meta' / 'episodes'}: episode {ep}: no '{col}' "
                                  "(the v3.0 episode metadata must give each video's segment)")
    return [(ds.video_file(ep, k), float(meta_row[f"videos/{k}/from_timestamp"]),
             float(meta_row[f"videos/{k}/to_timestamp"])) for k in ds.video_keys]


def _base_row(idx_row: dict) -> dict:
    length, fps = int(idx_row["length"]), float(idx_row["fps"])
    return {"episode_id": idx_row["episode_id"], "episode_index": int(idx_row["episode_index"]),
            "task": idx_row["task"], "length": length, "fps": fps, "seconds": length / fps,
            "kept": False, "reason": None, "reason_code": None, "video_status": None,
            "video_frames": None, "black_fraction": None, "mean_sq_jerk": None,
            "consistency_dtw": None}


def process_episode(ds: LeRobotV3, idx_row: dict, vectors: dict | DataFileError,
                    field_map: FieldMap, transforms, th: Thresholds, reader: VideoReader,
                    schema: dict[str, pl.DataType], video: str = "check") -> EpisodeResult:
    """Canonicalize and gate one episode; never raises for bad episode data.

    ``video="none"``: no video gate (the episode's length is still checked against
    ``min_seconds``); ``video_status`` is ``skipped``."""
    row = _base_row(idx_row)
    index, fps, length = row["episode_index"], row["fps"], row["length"]
    canon = None
    if isinstance(vectors, DataFileError):
        row["reason"] = f"data_unreadable: {vectors}"
    elif (problem := rows_problem(vectors, length, fps, str(ds.dir / "meta" / "info.json"))):
        row["reason"] = problem
    else:
        try:
            canon = canonicalize_episode(vectors, field_map, episode_id=row["episode_id"],
                                         transforms=transforms)
            row["reason"] = _non_finite(canon)
            row["mean_sq_jerk"] = mean_sq_jerk(canon.action)
        except CanonicalizationError as err:
            row["reason"] = f"canonicalization: {err}"
    segments = [] if video == "none" else _segments(ds, ds.episode(index))
    video_check: VideoCheck = check_episode_video(reader, segments, length, fps, th)
    if video == "none" and video_check.ok:
        video_check = VideoCheck(VIDEO_SKIPPED)
    row.update(video_status=video_check.status, video_frames=video_check.video_frames,
               black_fraction=video_check.black_fraction)
    if row["reason"] is None and video_check.reason is not None:
        row["reason"] = video_check.reason
    row["kept"] = row["reason"] is None
    row["reason_code"] = None if row["kept"] else row["reason"].split(":", 1)[0]
    frames = _frames(canon, index, vectors, fps, schema) if row["kept"] and canon else None
    return EpisodeResult(row, frames)


def canonicalize_source(dataset_dir: str | Path, index_df: pl.DataFrame, field_map: FieldMap,
                        thresholds: Thresholds, source: str, *, progress: bool = True,
                        video: str = "check") -> tuple[pl.DataFrame, pl.DataFrame]:
    """``(frames_df, episodes_df)`` of one source (see the module docstring); ``video`` is
    the source's ``video:`` setting (``none``: no video gate)."""
    ds = LeRobotV3(dataset_dir)
    transforms = build_transforms(field_map)
    schema = frame_schema(field_map)
    idx = {int(r["episode_index"]): r for r in index_df.iter_rows(named=True)}
    reader = VideoReader()
    rows, frames = [], []
    try:
        for ep, vectors in tqdm(ds.iter_vectors(), total=len(idx), disable=not progress,
                                desc=f"canonical {source}", unit="ep"):
            if ep not in idx:
                continue
            res = process_episode(ds, idx.pop(ep), vectors, field_map, transforms,
                                  thresholds, reader, schema, video)
            rows.append(res.row)
            if res.frames is not None:
                frames.append(res.frames)
    finally:
        reader.close()
    for r in idx.values():  # in the index but not in the dataset's episode table
        row = _base_row(r)
        row.update(reason=f"data_unreadable: {ds.dir / 'meta' / 'episodes'}: episode "
                   f"{r['episode_index']} is in the index but not in the dataset",
                   reason_code="data_unreadable")
        rows.append(row)
    episodes_df = pl.DataFrame(rows, schema=EPISODE_SCHEMA).sort("episode_index")
    frames_df = (pl.concat(frames) if frames else pl.DataFrame(schema=schema))
    return frames_df.sort(["episode_index", "frame_index"]), episodes_df
