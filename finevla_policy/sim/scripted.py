"""Scripted demonstrations: waypoints for ManiSkill's ``pd_ee_pose`` controller (no mplib).

A demo is a sequence of named steps (approach, descend, grasp, lift, ...). Each step moves
one arm's TCP target along a path (line or arc) at the strategy's speed, or opens/closes the
gripper. Within a variant the :class:`Strategy` varies the execution: speed, pre-grasp
height, grasp yaw (which symmetric face, plus a few degrees of slop), transport path shape,
and an occasional missed first grasp that is retried. Phases are planned from the sim state
at the time they start (closed loop), so a retry re-reads where the object is.

All poses are world-frame ``[x, y, z]`` + quaternion xyzw; conversion to the controller's
root frame and XYZ Euler angles happens in :meth:`Executor._env_action`.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from finevla_policy.sim.tasks import TaskSpec, Variant

GRIP_OPEN = 0.04  # finger joint target (m): the recorded gripper action
GRIP_CLOSED = 0.0
DOWN = Rotation.from_euler("x", np.pi)  # TCP pointing down, fingers closing along world y
YAW_CENTER = 0.75  # TCP yaw (rad) that leaves the wrist joint most headroom both ways


@dataclass(frozen=True)
class Strategy:
    """How one demo is executed (part of its ground truth)."""

    speed: float  # TCP speed in free space (m/s)
    pregrasp_height: float  # hover height above the grasp point before descending (m)
    carry_height: float  # transport height of the TCP above the table (m)
    yaw_face: int  # which symmetric grasp yaw (quarter turns for cubes, half turns for bars)
    yaw_jitter_deg: float  # deliberate misalignment of the grasp yaw
    path: str  # transport path: "lift_move_lower" | "arc" | "diagonal"
    retry: bool  # the first grasp misses on purpose, then is retried
    miss_offset: float  # how far the missed grasp is off (m)
    grip_steps: int  # control steps the gripper is given to close/open
    arm: str = "main"
    extra: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


PATHS = ("lift_move_lower", "arc", "diagonal")


def sample_strategy(task: TaskSpec, variant: Variant, rng: np.random.Generator,
                    retry_rate: float = 0.15) -> Strategy:
    arm = variant.params.get("arm", "main")
    return Strategy(
        speed=float(rng.choice([0.16, 0.22, 0.3])) * float(rng.uniform(0.9, 1.1)),
        pregrasp_height=float(rng.uniform(0.06, 0.14)),
        carry_height=float(rng.uniform(0.12, 0.2)),
        yaw_face=int(rng.integers(0, 2)),
        yaw_jitter_deg=float(rng.uniform(-8, 8)),
        path=str(rng.choice(PATHS)),
        retry=bool(rng.uniform() < retry_rate),
        miss_offset=float(rng.uniform(0.04, 0.055)),
        grip_steps=int(rng.integers(4, 7)),
        arm=arm,
        extra={"turn_deg": float(variant.params.get("angle_deg", 0.0))},
    )


@dataclass
class StepMark:
    name: str
    arm: str
    start: int  # first frame index of the step
    end: int = -1  # one past its last frame
    info: dict[str, Any] = field(default_factory=dict)


def _canon(q_xyzw: np.ndarray) -> np.ndarray:
    """Unit quaternion with w >= 0 (the same rotation)."""
    q = np.asarray(q_xyzw, dtype=np.float64)
    q = q / np.linalg.norm(q)
    return -q if q[3] < 0 else q


def yaw_of(q_xyzw: np.ndarray) -> float:
    return float(Rotation.from_quat(q_xyzw).as_euler("ZYX")[0])


def down_quat(yaw: float) -> np.ndarray:
    """TCP pointing down, rotated by ``yaw`` about world z (fingers close along yaw+90°)."""
    return (Rotation.from_euler("z", yaw) * DOWN).as_quat()


def grasp_yaw(obj_yaw: float, symmetry: float, face: int, jitter_deg: float,
              delta: float = 0.0) -> float:
    """A TCP yaw aligned with the object's faces that leaves room to turn by ``delta``.

    Panda's wrist joint is ``q7 ~ 0.78 - yaw`` within [-2.9, 2.9], and the TCP must turn
    there from its home yaw 0 along the short way (|yaw| < pi), so the start and end yaw
    must both lie in about [-2.0, 2.8]. Among the symmetric yaws in that window the one
    nearest the window's centre is face 0; face 1 is the next one if it is not far off.
    """
    lo, hi = -2.0 - min(delta, 0.0), 2.8 - max(delta, 0.0)
    center = YAW_CENTER - delta / 2
    cands = [obj_yaw + k * symmetry for k in range(-6, 7)]
    cands = sorted((c for c in cands if lo <= c <= hi), key=lambda c: abs(c - center))
    if not cands:
        raise ValueError(f"no grasp yaw for object yaw {obj_yaw:.2f} turning by {delta:.2f}")
    choice = cands[1] if face == 1 and len(cands) > 1 and abs(cands[1] - center) < 1.3 \
        else cands[0]
    return choice + math.radians(jitter_deg)


class Executor:
    """Steps an env with per-arm TCP targets and records every frame."""

    def __init__(self, env, arms: tuple[str, ...], record_frame, fps: int, obs=None):
        self.env = env
        self.obs = obs  # the latest observation (cameras are read from it)
        self.u = env.unwrapped
        self.arms = arms
        self.fps = fps
        self.record_frame = record_frame  # callable(executor, action: dict[arm, array])
        self.target = {a: self.u.tcp_pose(a).copy() for a in arms}
        self.grip = {a: GRIP_OPEN for a in arms}
        self.steps: list[StepMark] = []
        self.frame = 0
        self.info: dict[str, Any] = {}

    # -- low level ----------------------------------------------------------------------
    def _env_action(self):
        from finevla_policy.sim.envs import BIMANUAL_BASES, SINGLE_BASE, ArmEnv

        out = {}
        for a in self.arms:
            base = np.array(BIMANUAL_BASES[a] if isinstance(self.u, ArmEnv) else SINGLE_BASE)
            t = self.target[a]
            eul = Rotation.from_quat(t[3:]).as_euler("XYZ")
            g = 1.0 if self.grip[a] > 0.5 * GRIP_OPEN else -1.0
            out[a] = np.concatenate([t[:3] - base, eul, [g]]).astype(np.float32)
        if isinstance(self.u, ArmEnv):
            return {"panda-0": out["left"], "panda-1": out["right"]}
        return out["main"]

    def tick(self) -> None:
        action = {a: np.concatenate([self.target[a][:3], _canon(self.target[a][3:]),
                                     [self.grip[a]]]) for a in self.arms}
        self.record_frame(self, action)
        self.obs, _, _, _, info = self.env.step(self._env_action())
        self.info = info
        self.frame += 1

    def begin(self, name: str, arm: str, **info) -> None:
        if self.steps and self.steps[-1].end < 0:
            self.steps[-1].end = self.frame
        self.steps.append(StepMark(name, arm, self.frame, info=info))

    def finish(self) -> None:
        if self.steps and self.steps[-1].end < 0:
            self.steps[-1].end = self.frame

    # -- motions ------------------------------------------------------------------------
    def move(self, arm: str, pos, quat=None, *, speed: float, shape: str = "line",
             peak: float | None = None, min_steps: int = 2, ang_speed: float = 1.6) -> None:
        start = self.target[arm].copy()
        pos = np.asarray(pos, dtype=np.float64)
        quat = start[3:] if quat is None else np.asarray(quat, dtype=np.float64)
        dist = float(np.linalg.norm(pos - start[:3]))
        if shape == "arc" and peak is not None:
            dist += 2 * max(0.0, peak - max(start[2], pos[2]))
        ang = (Rotation.from_quat(quat) * Rotation.from_quat(start[3:]).inv()).magnitude()
        n = max(min_steps, math.ceil(dist / (speed / self.fps)), math.ceil(ang / (ang_speed / self.fps)))
        slerp = Slerp([0, 1], Rotation.from_quat([start[3:], quat]))
        for i in range(1, n + 1):
            s = i / n
            s_smooth = 0.5 - 0.5 * math.cos(math.pi * s)  # ease in / out
            p = start[:3] + (pos - start[:3]) * s_smooth
            if shape == "arc" and peak is not None:
                lo = start[2] + (pos[2] - start[2]) * s_smooth
                p[2] = lo + (peak - max(start[2], pos[2])) * math.sin(math.pi * s_smooth) \
                    if peak > max(start[2], pos[2]) else lo
            self.target[arm] = np.concatenate([p, slerp(s_smooth).as_quat()])
            self.tick()

    def set_grip(self, arm: str, closed: bool, steps: int) -> None:
        self.grip[arm] = GRIP_CLOSED if closed else GRIP_OPEN
        for _ in range(steps):
            self.tick()

    def hold(self, steps: int) -> None:
        for _ in range(steps):
            self.tick()
