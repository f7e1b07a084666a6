"""Per-task action sequences and their frame cost, built from the canonical tables.

A frame is the concatenation of the canonical slices of one role (``action`` by default),
laid out arm by arm: the arm's joint slices (one L2 term, min-max normalised per dimension
across the task group), its EEF slices (position L2 + quaternion geodesic) and its gripper
slices (mean |Δ| over their dims). Arms sum their costs (SPEC §3).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np
import polars as pl

from finevla_pipeline.config import DTWSpec, FieldMap, SliceSpec
from finevla_pipeline.dedupe.dtw import CostSlice, FrameCost
from finevla_pipeline.storage import content_hash

CANONICAL_WIDTH = {"eef": 7}


def task_id(task: str) -> str:
    """Filesystem-safe, stable id of a task string: a short slug plus a hash."""
    slug = re.sub(r"[^a-z0-9]+", "_", str(task).lower()).strip("_")[:40].rstrip("_") or "task"
    return f"{slug}-{content_hash(str(task))[:8]}"


@dataclass(frozen=True)
class Layout:
    """Frame columns (``<role>.<slice>``, in frame order) and the matching frame cost."""

    columns: tuple[str, ...]
    widths: tuple[int, ...]
    joint_dims: np.ndarray  # bool mask over frame dims: joints (min-max normalised)
    cost: FrameCost

    @property
    def dim(self) -> int:
        return int(sum(self.widths))


def slice_width(sl: SliceSpec, role: str) -> int:
    ref = getattr(sl, role)
    return CANONICAL_WIDTH.get(sl.kind, ref.width if ref is not None else 0)


def build_layout(slices: list[SliceSpec], spec: DTWSpec, role: str) -> Layout:
    """Arm by arm (in field-map order): joints, EEF poses, grippers."""
    arms: list[str] = []
    for sl in slices:
        if sl.arm not in arms:
            arms.append(sl.arm)
    columns, widths, cost_slices, joint = [], [], [], []
    off = 0
    for arm in arms:
        for kind in ("joint", "eef", "gripper"):
            group = [s for s in slices if s.arm == arm and s.kind == kind]
            if not group:
                continue
            ws = [slice_width(s, role) for s in group]
            columns += [f"{role}.{s.name}" for s in group]
            widths += ws
            joint += [kind == "joint"] * sum(ws)
            if kind == "eef":
                for s, w in zip(group, ws, strict=True):
                    cost_slices.append(CostSlice("eef", off, w, arm, s.name))
                    off += w
            else:
                cost_slices.append(CostSlice(kind, off, sum(ws), arm,  # type: ignore[arg-type]
                                             "+".join(s.name for s in group)))
                off += sum(ws)
    cost = FrameCost(tuple(cost_slices), w_pos=spec.w_pos, w_rot=spec.w_rot, w_grip=spec.w_grip)
    return Layout(tuple(columns), tuple(widths), np.asarray(joint, bool), cost)


def episode_matrices(frames_df: pl.DataFrame, columns: tuple[str, ...] | list[str]
                     ) -> dict[str, np.ndarray]:
    """episode_id -> (T, D) float64 frames of the given list columns, in frame order."""
    missing = [c for c in columns if c not in frames_df.columns]
    if missing:
        raise KeyError(f"canonical frames lack columns {missing}; have {frames_df.columns}")
    if frames_df.height == 0:
        return {}
    df = frames_df.sort("episode_index", "frame_index")
    parts = [np.asarray(df[c].to_numpy(), np.float64).reshape(df.height, -1) for c in columns]
    full = np.concatenate(parts, axis=1) if parts else np.zeros((df.height, 0))
    ids = df["episode_id"].to_numpy()
    bad = ~np.isfinite(full).all(axis=1)
    if bad.any():
        r = int(np.argmax(bad))
        col_of = np.repeat(np.arange(len(columns)), [p.shape[1] for p in parts])
        c = columns[int(col_of[int(np.argmax(~np.isfinite(full[r])))])]
        raise ValueError(f"canonical frames: episode {ids[r]} has a non-finite value in {c} "
                         f"at frame_index {int(df['frame_index'][r])}")
    cuts = np.flatnonzero(ids[1:] != ids[:-1]) + 1
    starts = np.r_[0, cuts]
    stops = np.r_[cuts, len(ids)]
    return {str(ids[a]): full[a:b] for a, b in zip(starts, stops, strict=True)}


def minmax_normalise(mats: list[np.ndarray], dims: np.ndarray) -> list[np.ndarray]:
    """Scale the masked dims to [0, 1] by their min/max over all ``mats`` (constant -> 0)."""
    if not mats or not dims.any():
        return mats
    stacked = np.concatenate([m[:, dims] for m in mats])
    lo, hi = stacked.min(axis=0), stacked.max(axis=0)
    span = np.where(hi > lo, hi - lo, 1.0)
    out = []
    for m in mats:
        m = m.copy()
        m[:, dims] = np.where(hi > lo, (m[:, dims] - lo) / span, 0.0)
        out.append(m)
    return out


@dataclass(frozen=True)
class TaskSequences:
    """The kept episodes of one task: ``seqs[k]`` is ``Float[np.ndarray, "T D"]``."""

    task: str
    task_id: str
    episode_ids: tuple[str, ...]
    seqs: tuple[np.ndarray, ...]
    cost: FrameCost
    role: str


def dedupe_layout(field_map: FieldMap, spec: DTWSpec) -> Layout:
    """Action slices (SPEC §3); a field map without actions falls back to its states."""
    role = "action" if any(s.action is not None for s in field_map.slices) else "state"
    slices = [s for s in field_map.slices if getattr(s, role) is not None]
    return build_layout(slices, spec, role)


def task_sequences(frames_df: pl.DataFrame, episodes_df: pl.DataFrame, field_map: FieldMap,
                   spec: DTWSpec) -> list[TaskSequences]:
    """One entry per task of the kept episodes, tasks and episodes in sorted order."""
    layout = dedupe_layout(field_map, spec)
    kept = episodes_df.filter(pl.col("kept")) if "kept" in episodes_df.columns else episodes_df
    ids = kept["episode_id"].to_list()
    mats = episode_matrices(frames_df.filter(pl.col("episode_id").is_in(ids)), layout.columns)
    out = []
    for task in sorted({str(t) for t in kept["task"].to_list()}):
        ids = sorted((e for e in kept.filter(pl.col("task") == task)["episode_id"].to_list()
                      if e in mats), key=_episode_sort_key)
        if not ids:
            continue
        seqs = minmax_normalise([mats[e] for e in ids], layout.joint_dims)
        out.append(TaskSequences(task, task_id(task), tuple(ids), tuple(seqs), layout.cost,
                                 layout.columns[0].split(".", 1)[0]))
    return out


def _episode_sort_key(eid: str) -> tuple[str, int]:
    src, _, idx = eid.rpartition("/")
    return (src, int(idx)) if idx.isdigit() else (eid, -1)
