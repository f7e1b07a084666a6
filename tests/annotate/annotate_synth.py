"""Synthetic canonical trajectories with known facts, for the kinematic annotator tests.

A trajectory is a list of segments; each moves the end-effector (min-jerk) by a displacement
and/or yaw, optionally toggling the gripper, with short pauses between. The expected facts
(primitive, direction, rotation, approach) are known by construction.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import polars as pl
from scipy.spatial.transform import Rotation

from finevla_pipeline.annotate.kinematic import ArmSignals, EpisodeSignals

FPS = 30.0


@dataclass(frozen=True)
class Seg:
    kind: str  # "move" | "close" | "open"
    d: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw_deg: float = 0.0
    seconds: float = 1.0
    pause_s: float = 0.4


def _minjerk(n: int) -> np.ndarray:
    s = np.linspace(0, 1, n)
    return 10 * s**3 - 15 * s**4 + 6 * s**5


def arm_track(segs: list[Seg], start=(0.4, 0.0, 0.3), noise=0.0, seed=0, grip_closed=1.0):
    """Return (eef Tx7 quat_xyzw, gripper state T, gripper cmd T)."""
    rng = np.random.default_rng(seed)
    pos, yaw, g = np.array(start, float), 0.0, 0.0
    P, Y, G, C = [], [], [], []
    for s in segs:
        n = max(2, int(s.seconds * FPS))
        prof = _minjerk(n)
        if s.kind == "move":
            for u in prof:
                P.append(pos + u * np.array(s.d))
                Y.append(yaw + u * s.yaw_deg)
                G.append(g)
                C.append(g)
            pos, yaw = pos + np.array(s.d), yaw + s.yaw_deg
        else:
            target = grip_closed if s.kind == "close" else 0.0
            n = int(0.5 * FPS)
            for u in _minjerk(n):
                P.append(pos.copy())
                Y.append(yaw)
                G.append(g + u * (target - g))
                C.append(target)
            g = target
        for _ in range(int(s.pause_s * FPS)):
            P.append(pos.copy())
            Y.append(yaw)
            G.append(g)
            C.append(g)
    P = np.array(P) + noise * rng.standard_normal((len(P), 3))
    base_q = Rotation.from_euler("y", 180, degrees=True)  # gripper pointing down
    q = (Rotation.from_euler("z", np.array(Y)[:, None], degrees=True) * base_q).as_quat()
    q[q[:, 3] < 0] *= -1
    return np.concatenate([P, q], 1), np.array(G), np.array(C)


def pad_track(track, n):
    eef, g, c = track
    k = n - len(eef)
    if k <= 0:
        return eef[:n], g[:n], c[:n]
    return (np.concatenate([eef, np.repeat(eef[-1:], k, 0)]),
            np.concatenate([g, np.repeat(g[-1:], k)]), np.concatenate([c, np.repeat(c[-1:], k)]))


def episode(arms: dict[str, list[Seg]], eid="synth/0", noise=0.0, seed=0, objects=None):
    tracks = {a: arm_track(s, start=(0.4, 0.25 if a == "left" else -0.25 if a == "right" else 0.0,
                                      0.3), noise=noise, seed=seed + i)
              for i, (a, s) in enumerate(arms.items())}
    n = max(len(t[0]) for t in tracks.values())
    tracks = {a: pad_track(t, n) for a, t in tracks.items()}
    ts = np.arange(n) / FPS
    sigs = {a: ArmSignals(a, eef=t[0], gripper=t[1], gripper_cmd=t[2]) for a, t in tracks.items()}
    return EpisodeSignals(eid, ts, sigs, None, dict(objects or {}))


PICK_PLACE = [
    Seg("move", (0.05, 0.0, 0.0), seconds=0.8),  # toward the object
    Seg("move", (0.0, 0.0, -0.12)),  # descend onto it: approach moving down
    Seg("close"),
    Seg("move", (0.0, 0.0, 0.12)),  # lift
    Seg("move", (0.10, 0.15, 0.0), seconds=1.5),  # move forward + left
    Seg("move", (0.0, 0.0, -0.10)),  # place
    Seg("open"),
    Seg("move", (0.0, 0.0, 0.10)),  # retreat up
]
PICK_PLACE_PRIMS = ["approach", "approach", "grasp", "lift", "move", "place", "release", "retreat"]


def to_frames(sig: EpisodeSignals, episode_index: int, source="synth",
              joint_only=False) -> pl.DataFrame:
    """Canonical frames.parquet rows (the format of docs/ingest.md, "Output layout") for one synthetic episode."""
    n = len(sig.timestamps)
    cols: dict[str, object] = {
        "episode_id": [f"{source}/{episode_index}"] * n,
        "episode_index": [episode_index] * n,
        "frame_index": list(range(n)),
        "timestamp": sig.timestamps.tolist(),
    }
    for a, s in sig.arms.items():
        if joint_only:
            j = np.concatenate([s.eef[:, :3] * 3.0, s.eef[:, 3:5]], 1)  # fake joints
            cols[f"state.{a}_arm"] = j.tolist()
            cols[f"action.{a}_arm"] = np.concatenate([j[1:], j[-1:]]).tolist()
        else:
            cols[f"state.{a}_eef"] = s.eef.tolist()
            cols[f"action.{a}_eef"] = np.concatenate([s.eef[1:], s.eef[-1:]]).tolist()
        cols[f"state.{a}_gripper"] = s.gripper[:, None].tolist()
        cols[f"action.{a}_gripper"] = s.gripper_cmd[:, None].tolist()
    return pl.DataFrame(cols)


def _field_map(arms, width, name, kind, tag):
    """Per arm: ``width - 1`` values of ``kind`` (``tag``), then one gripper value."""
    from finevla_pipeline.config import FieldMap, SliceSpec, VecRef

    slices = []
    for i, a in enumerate(arms):
        o, g = width * i, width * (i + 1) - 1
        slices.append(SliceSpec(name=f"{a}_{name}", arm=a, kind=kind,
                                state=VecRef(start=o, stop=g, tag=tag),
                                action=VecRef(start=o, stop=g, tag=tag)))
        slices.append(SliceSpec(name=f"{a}_gripper", arm=a, kind="gripper",
                                state=VecRef(start=g, stop=g + 1, tag="abs_joint"),
                                action=VecRef(start=g, stop=g + 1, tag="abs_joint")))
    return FieldMap(slices=slices)


def eef_field_map(arms=("main",)):
    return _field_map(arms, 8, "eef", "eef", "abs_quat")


def joint_field_map(arms=("main",)):
    return _field_map(arms, 6, "arm", "joint", "abs_joint")


def tiny_frameset(episode_id="synth/0", n=4, views=("observation.images.front",)):
    from finevla_pipeline.annotate.frames import FrameSet, ViewFrames, view_roles

    roles = view_roles(list(views))
    ts = np.arange(n) / 4.0
    vs = []
    for k, key in enumerate(views):
        imgs = np.zeros((n, 16, 16, 3), np.uint8)
        imgs[..., 0] = (np.arange(n) * 40 + k * 7)[:, None, None]
        vs.append(ViewFrames(key, roles[key], ts, imgs))
    vs.sort(key=lambda v: v.role != "main")
    return FrameSet(episode_id, tuple(vs), 4.0)
