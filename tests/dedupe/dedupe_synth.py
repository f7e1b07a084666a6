"""Synthetic canonical tables (the format of docs/ingest.md, "Output layout") with planted execution strategies, and the
real G1 v2.1 recordings turned into canonical tables directly (26 absolute joints)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import polars as pl
from scipy.spatial.transform import Rotation

from finevla_pipeline.config import FieldMap, load_preset

EEF_FIELD_MAP = FieldMap.model_validate({"slices": [
    {"name": "arm", "kind": "eef", "state": {"start": 0, "stop": 7, "tag": "abs_quat"},
     "action": {"start": 0, "stop": 7, "tag": "abs_quat"}},
    {"name": "grip", "kind": "gripper", "state": {"start": 7, "stop": 8, "tag": "abs_joint"},
     "action": {"start": 7, "stop": 8, "tag": "abs_joint"}},
]})

# strategies: (gripper close fraction, path lift height m, final yaw rad)
STRATEGIES = [(0.3, 0.05, 0.0), (0.7, 0.05, 0.0), (0.3, 0.2, 0.0), (0.3, 0.05, 0.3),
              (0.7, 0.2, 0.3)]


def strategy_episode(rng: np.random.Generator, strategy: int, T: int | None = None
                     ) -> tuple[np.ndarray, np.ndarray]:
    """(state, action) of one episode, (T, 8) each: pos, quat xyzw (w >= 0), gripper."""
    close, lift, yaw = STRATEGIES[strategy]
    T = T or int(rng.integers(70, 130))
    u = np.linspace(0, 1, T)
    warp = u ** rng.uniform(0.7, 1.4)  # speed variation within a strategy
    start = np.array([0.4, -0.2, 0.1]) + rng.normal(0, 0.003, 3)
    goal = np.array([0.5, 0.2, 0.1]) + rng.normal(0, 0.003, 3)
    pos = start + np.outer(warp, goal - start)
    pos[:, 2] += lift * np.sin(np.pi * warp)
    pos += rng.normal(0, 0.0005, pos.shape)
    rot = Rotation.from_euler("z", (yaw * warp + rng.normal(0, 0.002))[:, None])
    q = rot.as_quat()
    q *= np.where(q[:, 3:4] < 0, -1.0, 1.0)
    g = (warp > close + rng.normal(0, 0.01)).astype(float)[:, None]
    state = np.hstack([pos, q, g])
    action = np.vstack([state[1:], state[-1:]])
    action[:, :3] += rng.normal(0, 0.0005, (T, 3))
    return state, action


def canonical_tables(source: str, episodes: list[tuple[np.ndarray, np.ndarray]],
                     tasks: list[str], columns: dict[str, tuple[int, int]] | None = None,
                     fps: float = 10.0) -> tuple[pl.DataFrame, pl.DataFrame]:
    """frames/episodes tables; ``columns`` maps slice name -> [start, stop) of the vectors."""
    columns = columns or {"arm": (0, 7), "grip": (7, 8)}
    frames, rows = [], []
    rng = np.random.default_rng(0)
    for i, ((state, action), task) in enumerate(zip(episodes, tasks, strict=True)):
        T = len(state)
        cols: dict[str, object] = {
            "episode_id": [f"{source}/{i}"] * T, "episode_index": np.full(T, i, np.int64),
            "frame_index": np.arange(T, dtype=np.int64), "timestamp": np.arange(T) / fps}
        for role, arr in (("state", state), ("action", action)):
            for name, (a, b) in columns.items():
                cols[f"{role}.{name}"] = pl.Series(np.ascontiguousarray(arr[:, a:b]),
                                                   dtype=pl.Array(pl.Float64, b - a))
        frames.append(pl.DataFrame(cols))
        rows.append({"episode_id": f"{source}/{i}", "episode_index": i, "task": task,
                     "length": T, "fps": fps, "seconds": T / fps, "kept": True, "reason": None,
                     "reason_code": None, "video_status": "ok", "video_frames": T,
                     "black_fraction": 0.0, "mean_sq_jerk": float(rng.uniform(1, 3)),
                     "consistency_dtw": None})
    return pl.concat(frames), pl.DataFrame(rows, schema_overrides={"consistency_dtw": pl.Float64,
                                                                  "reason": pl.String,
                                                                  "reason_code": pl.String})


def planted(source: str = "syn", per: int = 8, strategies: tuple[int, ...] = (0, 1, 2, 3),
            seed: int = 0, task: str = "pick the cube") -> tuple[pl.DataFrame, pl.DataFrame,
                                                                  np.ndarray]:
    rng = np.random.default_rng(seed)
    eps, labels = [], []
    for s in strategies:
        for _ in range(per):
            eps.append(strategy_episode(rng, s))
            labels.append(s)
    order = rng.permutation(len(eps))  # strategies interleaved in episode order
    eps = [eps[k] for k in order]
    labels = np.asarray(labels)[order]
    frames, episodes = canonical_tables(source, eps, [task] * len(eps))
    return frames, episodes, labels


G1_PRESET = "g1_inspire_26"


def g1_canonical(dataset: Path, source: str = "g1") -> tuple[pl.DataFrame, pl.DataFrame,
                                                             FieldMap]:
    """Canonical tables of the G1 v2.1 recordings: joints absolute, hands mapped to [0, 1]
    with 0 = open (the preset says 1.0 reads open)."""
    fm = load_preset(G1_PRESET)
    task = "Pick up the yellow bottle on the table."
    eps = []
    for p in sorted((dataset / "data").glob("chunk-*/episode_*.parquet")):
        df = pl.read_parquet(p)
        st = np.stack(df["observation.state"].to_numpy()).astype(np.float64)
        ac = np.stack(df["action"].to_numpy()).astype(np.float64)
        for sl in fm.slices:
            if sl.kind == "gripper":
                a, b = sl.state.start, sl.state.stop
                for arr in (st, ac):
                    arr[:, a:b] = (arr[:, a:b] - sl.gripper_open) / (
                        sl.gripper_closed - sl.gripper_open)
        eps.append((st, ac))
    cols = {sl.name: (sl.state.start, sl.state.stop) for sl in fm.slices}
    frames, episodes = canonical_tables(source, eps, [task] * len(eps), cols, fps=30.0)
    return frames, episodes, fm


# Planted grasp strategies of one pick task (the shapes of issue 14): a top grasp, a side
# grasp (approach along +y, hand turned 90 deg about x), a top grasp with the wrist yawed
# 45 deg, and a top grasp whose first close misses and is retried. Per demo, as in the sim
# suite's scripts: object position +-3 cm, pre-grasp height 6-14 cm, a constant grasp-yaw
# slop of up to 8 deg, segment speeds +-20 %. The strategies are separated unevenly (yaw
# least, retry most), which a single largest-relative-gap cut merges.
GRASPS = ("top", "side", "yaw", "retry")
_Q_DOWN = Rotation.from_euler("x", np.pi)  # fingers pointing down


def _smooth_path(rng: np.random.Generator, knots: np.ndarray, T: int
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Piecewise-linear path through ``knots`` (K, 3) with per-segment speed jitter, and
    the knot index reached at each frame (the gripper follows the path's phases)."""
    seg = rng.uniform(0.8, 1.2, len(knots) - 1)
    t = np.concatenate([[0.0], np.cumsum(seg)]) / seg.sum()
    u = np.linspace(0, 1, T) ** rng.uniform(0.85, 1.15)
    pos = np.stack([np.interp(u, t, knots[:, d]) for d in range(3)], axis=1)
    return pos, np.searchsorted(t, u, side="right") - 1


def grasp_episode(rng: np.random.Generator, kind: str, T: int | None = None
                  ) -> tuple[np.ndarray, np.ndarray]:
    """(state, action) of one planted grasp, (T, 8): pos, quat xyzw (w >= 0), gripper."""
    T = T or int(rng.integers(80, 120))
    obj = np.array([0.5, 0.0, 0.02]) + [*rng.uniform(-0.03, 0.03, 2), 0.0]
    home = np.array([0.3, 0.0, 0.25]) + rng.normal(0, 0.003, 3)
    up = obj + [0, 0, rng.uniform(0.06, 0.14)]
    if kind == "side":
        pre = obj + [0, 0.12, 0.0]
        knots = np.stack([home, pre + [0, 0, 0.05], pre, obj, obj, up])
        hand = _Q_DOWN * Rotation.from_euler("x", np.pi / 2)
    else:
        knots = np.stack([home, up, obj, obj, up])
        hand = _Q_DOWN * Rotation.from_euler("z", np.pi / 4 if kind == "yaw" else 0.0)
    if kind == "retry":  # first descent lands 5 cm off, closes on nothing, backs off
        miss = obj + [0.05, 0, 0]
        knots = np.stack([home, miss + [0, 0, 0.12], miss, miss, miss + [0, 0, 0.1], up, obj,
                          obj, up])
    pos, phase = _smooth_path(rng, knots, T)
    pos += rng.normal(0, 0.0005, (T, 3))
    yaw0 = rng.uniform(-np.radians(8), np.radians(8))
    slop = Rotation.from_euler("z", yaw0 + rng.normal(0, 0.01, (T, 1)))
    q = (slop * hand).as_quat()
    q *= np.where(q[:, 3:4] < 0, -1.0, 1.0)
    if kind == "retry":  # closed at the miss, open again, closed on the object
        g = (phase == 3) | (phase >= 7)
    else:  # closed from the dwell at the object (second-to-last segment) on
        g = phase >= len(knots) - 3
    g = g.astype(float)[:, None]
    state = np.hstack([pos, q, g])
    action = np.vstack([state[1:], state[-1:]])
    return state, action


def planted_grasps(per: int = 10, kinds: tuple[str, ...] = ("top", "side", "yaw"),
                   seed: int = 0, duplicates: int = 0, source: str = "syn"
                   ) -> tuple[pl.DataFrame, pl.DataFrame, np.ndarray]:
    """Canonical tables of ``per`` demos per grasp kind (interleaved), plus ``duplicates``
    exact copies of the first demo; labels are the kind's index in ``GRASPS``."""
    rng = np.random.default_rng(seed)
    eps, labels = [], []
    for kind in kinds:
        for _ in range(per):
            eps.append(grasp_episode(rng, kind))
            labels.append(GRASPS.index(kind))
    order = rng.permutation(len(eps))
    eps = [eps[k] for k in order]
    labels = list(np.asarray(labels)[order])
    for _ in range(duplicates):
        eps.append((eps[0][0].copy(), eps[0][1].copy()))
        labels.append(labels[0])
    frames, episodes = canonical_tables(source, eps, ["pick the block"] * len(eps))
    return frames, episodes, np.asarray(labels)
