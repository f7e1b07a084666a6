"""Action–state consistency gate (SPEC §2, second half).

Per kept episode: DTW (SPEC §3 cost, path-length normalised) between the canonical absolute
action targets of rows ``0..T-2`` and the states of rows ``1..T-1`` (action row t is the
target for state t+1), over the slices that have both an action and a state. Joint dims are
min-max normalised per dimension across the whole source (states and actions together, one
affine map, so distances are in normalised units). The threshold is
``Thresholds.consistency`` when set, else ``median + consistency_mad_k · MAD`` of the
source's distances (MAD unscaled). Episodes above it are rejected with a reason; nothing is
dropped: the caller keeps every row and filters frames by ``kept``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import polars as pl

from finevla_pipeline.config import DTWSpec, FieldMap, Thresholds
from finevla_pipeline.dedupe.dtw import FrameCost, paired_distance
from finevla_pipeline.dedupe.sequences import build_layout, episode_matrices, minmax_normalise

REASON_CODE = "action_state_inconsistent"


def _weights(cost: DTWSpec | FrameCost | None) -> DTWSpec:
    if cost is None:
        return DTWSpec()
    return DTWSpec(w_pos=cost.w_pos, w_rot=cost.w_rot, w_grip=cost.w_grip)


def _threshold(d: np.ndarray, th: Thresholds) -> tuple[float | None, dict[str, Any]]:
    if th.consistency is not None:
        return float(th.consistency), {"threshold_source": "config"}
    if d.size == 0:
        return None, {"threshold_source": "none: no episode could be judged"}
    med = float(np.median(d))
    mad = float(np.median(np.abs(d - med)))
    value = med + th.consistency_mad_k * mad
    source = f"median + {th.consistency_mad_k:g}*MAD"
    if value < th.consistency_floor:
        value, source = th.consistency_floor, f"floor ({source} = {value:.3g} is below it)"
    return value, {"threshold_source": source, "median": med, "mad": mad}


def _with_column(df: pl.DataFrame, name: str, values: list, dtype: pl.DataType) -> pl.DataFrame:
    return df.with_columns(pl.Series(name, values, dtype=dtype))


def consistency_gate(frames_df: pl.DataFrame, episodes_df: pl.DataFrame, field_map: FieldMap,
                     thresholds: Thresholds, cost: DTWSpec | FrameCost | None = None, *,
                     threads: int | None = None) -> tuple[pl.DataFrame, dict[str, Any]]:
    """Judge every kept episode; returns the updated episodes table and a summary.

    ``cost`` supplies only the weights (w_pos, w_rot, w_grip); the layout comes from the
    field map. Rejected rows get ``kept=False``, ``reason="action_state_inconsistent:
    dtw=… > threshold=…"`` (and ``reason_code`` when the table has that column);
    ``consistency_dtw`` holds every judged episode's distance.
    """
    both = [s for s in field_map.slices if s.action is not None and s.state is not None]
    skipped = {s.name: "no action" if s.action is None else "no state"
               for s in field_map.slices if s not in both}
    ep = episodes_df
    if "consistency_dtw" not in ep.columns:
        ep = ep.with_columns(pl.lit(None, pl.Float64).alias("consistency_dtw"))
    info: dict[str, Any] = {"skipped_slices": skipped, "judged": 0, "rejected": 0,
                            "threshold": None, "skipped": None}
    if not both:
        info["skipped"] = ("no slice has both an action and a state: "
                           f"{sorted(skipped)}; gate not applied")
        return ep, info
    spec = _weights(cost)
    la, ls = build_layout(both, spec, "action"), build_layout(both, spec, "state")
    info["slices"] = [s.name for s in both]
    kept_ids = set(ep.filter(pl.col("kept"))["episode_id"].to_list())
    fr = frames_df.filter(pl.col("episode_id").is_in(list(kept_ids)))
    act, sta = episode_matrices(fr, la.columns), episode_matrices(fr, ls.columns)
    ids = sorted(e for e in act if len(act[e]) >= 2)
    info["too_short"] = sorted(e for e in act if len(act[e]) < 2)
    info["missing_frames"] = sorted(kept_ids - set(act))
    xs = [act[e][:-1] for e in ids]
    ys = [sta[e][1:] for e in ids]
    both_mats = minmax_normalise(xs + ys, la.joint_dims)
    d = paired_distance(both_mats[:len(ids)], both_mats[len(ids):], la.cost, threads=threads) \
        if ids else np.zeros(0)
    thr, extra = _threshold(d, thresholds)
    info.update(extra, threshold=thr, judged=len(ids))
    dist = dict(zip(ids, d.tolist(), strict=True))
    reject = {e: v for e, v in dist.items() if thr is not None and v > thr}
    info["rejected"] = len(reject)
    info["rejected_ids"] = sorted(reject)
    rows = ep.select("episode_id", "kept", "reason", "consistency_dtw").to_dicts()
    for r in rows:
        e = r["episode_id"]
        if e in dist:
            r["consistency_dtw"] = dist[e]
        if e in reject:
            r["kept"] = False
            r["reason"] = f"{REASON_CODE}: dtw={reject[e]:.6g} > threshold={thr:.6g}"
    ep = _with_column(ep, "consistency_dtw", [r["consistency_dtw"] for r in rows], pl.Float64)
    ep = _with_column(ep, "kept", [r["kept"] for r in rows], pl.Boolean)
    ep = _with_column(ep, "reason", [r["reason"] for r in rows], pl.String)
    if "reason_code" in ep.columns:
        codes = [REASON_CODE if r["episode_id"] in reject else c
                 for r, c in zip(rows, ep["reason_code"].to_list(), strict=True)]
        ep = _with_column(ep, "reason_code", codes, pl.String)
    return ep, info
