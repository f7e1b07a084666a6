"""Factor detectors that read the sim state of a rollout (no labels, no instructions).

They take a :class:`SimLog` (what the sim showed at each control step) and answer the
steerability questions of SPEC §10: which object was lifted, which arm moved, from which
direction the gripper approached before contact, by what signed angle the object turned,
and which of a task's ordered subgoals were reached (proportional credit, the language-
critical subgoal marked). They work on a scripted demo's log and on a policy rollout alike.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

CUBE = 0.02
LIFT_MIN = 0.03  # m above the start height that counts as lifted
MOVE_MIN = 0.05  # m of TCP path that counts as an arm having moved


@dataclass
class SimLog:
    """Per-step sim state. Poses are ``[x, y, z, qx, qy, qz, qw]`` in the world frame.

    tcp: Float[np.ndarray, "T A 7"]; objects: Float[np.ndarray, "T O 7"];
    grasp: Bool[np.ndarray, "T A O"] (the sim's is_grasping per arm and object);
    grip_cmd: the commanded finger opening per arm (0.04 open, 0 closed).
    """

    arms: tuple[str, ...]
    objects: tuple[str, ...]
    tcp: np.ndarray
    obj: np.ndarray
    grasp: np.ndarray
    grip_cmd: np.ndarray | None = None  # Float[np.ndarray, "T A"]: commanded finger target
    zones: dict[str, np.ndarray] = field(default_factory=dict)  # name -> xy

    def obj_index(self, name: str) -> int:
        return self.objects.index(name)


def lifted_object(log: SimLog) -> str | None:
    """The object that rose highest above its start (None if none rose LIFT_MIN)."""
    rise = log.obj[:, :, 2].max(axis=0) - log.obj[0, :, 2]
    i = int(np.argmax(rise))
    return log.objects[i] if rise[i] >= LIFT_MIN else None


def grasped_objects(log: SimLog) -> dict[str, list[str]]:
    return {a: [o for j, o in enumerate(log.objects) if log.grasp[:, i, j].any()]
            for i, a in enumerate(log.arms)}


def moved_arms(log: SimLog) -> list[str]:
    """Arms whose TCP travelled at least MOVE_MIN (path length)."""
    steps = np.linalg.norm(np.diff(log.tcp[:, :, :3], axis=0), axis=-1).sum(axis=0)
    return [a for a, d in zip(log.arms, steps) if d >= MOVE_MIN]


def active_arm(log: SimLog) -> str | None:
    """The arm that grasped something; else the one that moved most."""
    held = [a for a, objs in grasped_objects(log).items() if objs]
    if len(held) == 1:
        return held[0]
    if len(held) > 1:
        return "both"
    steps = np.linalg.norm(np.diff(log.tcp[:, :, :3], axis=0), axis=-1).sum(axis=0)
    return log.arms[int(np.argmax(steps))] if steps.max() >= MOVE_MIN else None


def classify_approach(tcp_positions: np.ndarray, window: float = 0.04) -> str:
    """Direction of the last ``window`` m of TCP motion before contact.

    ``top`` when mostly downward; otherwise the side the gripper came from in the world
    frame (+x forward, +y left): moving toward -y means it came from the ``left``.
    """
    p = np.asarray(tcp_positions, dtype=np.float64)[:, :3]
    end = p[-1]
    dist = np.linalg.norm(p - end, axis=1)
    far = np.nonzero(dist >= window)[0]
    start = p[far[-1]] if len(far) else p[0]
    d = end - start
    if np.linalg.norm(d) < 1e-6:
        return "none"
    if -d[2] >= 0.7 * np.linalg.norm(d):
        return "top"
    if abs(d[1]) >= abs(d[0]):
        return "left" if d[1] < 0 else "right"
    return "front" if d[0] < 0 else "back"


def approach_direction(log: SimLog, obj: str) -> str | None:
    """Approach side for the first grasp of ``obj`` (by any arm); None if never grasped."""
    j = log.obj_index(obj)
    held = log.grasp[:, :, j]
    if not held.any():
        return None
    t, a = np.argwhere(held)[0]
    # the contact starts when the fingers begin to close: use motion up to the grasp frame,
    # skipping the frames at the end where the TCP stood still while closing
    p = log.tcp[: t + 1, a, :3]
    moving = np.nonzero(np.linalg.norm(np.diff(p, axis=0), axis=1) > 1e-3)[0]
    stop = moving[-1] + 2 if len(moving) else len(p)
    return classify_approach(p[:stop])


def yaw_track(q_xyzw: np.ndarray) -> np.ndarray:
    yaw = Rotation.from_quat(q_xyzw).as_euler("ZYX")[:, 0]
    return np.unwrap(yaw)


def rotation_angle_deg(log: SimLog, obj: str) -> float:
    """Signed yaw change of ``obj`` from start to end, unwrapped (counter-clockwise > 0)."""
    yaw = yaw_track(log.obj[:, log.obj_index(obj), 3:])
    return float(math.degrees(yaw[-1] - yaw[0]))


def long_axis_tilt_deg(q_xyzw: np.ndarray) -> float:
    """Angle (deg) between an object's long (body x) axis and the vertical: 0 = upright."""
    ax = Rotation.from_quat(q_xyzw).apply([1.0, 0.0, 0.0])
    return float(math.degrees(math.acos(min(1.0, abs(float(ax[2]))))))


def classify_pose(q_xyzw: np.ndarray, tol_deg: float = 15.0) -> str:
    """``upright`` (long axis within ``tol_deg`` of vertical), ``lying`` (within ``tol_deg``
    of horizontal) or ``tilted``."""
    tilt = long_axis_tilt_deg(q_xyzw)
    if tilt <= tol_deg:
        return "upright"
    return "lying" if tilt >= 90.0 - tol_deg else "tilted"


def final_pose(log: SimLog, obj: str) -> str:
    """The pose class of ``obj`` in the last frame (see :func:`classify_pose`)."""
    return classify_pose(log.obj[-1, log.obj_index(obj), 3:])


def in_zone(log: SimLog, obj: str, zone: str, radius: float = 0.055, t: int = -1) -> bool:
    p = log.obj[t, log.obj_index(obj)]
    return bool(np.linalg.norm(p[:2] - log.zones[zone]) < radius and p[2] < CUBE * 1.6)


def released(log: SimLog, obj: str) -> bool:
    return not log.grasp[-1, :, log.obj_index(obj)].any()


@dataclass(frozen=True)
class Subgoal:
    name: str
    done: bool
    critical: bool = False  # the language-critical subgoal of the variant


def subgoals(task_id: str, params: dict, log: SimLog) -> list[Subgoal]:
    """Ordered subgoals of a task variant; a later one only counts if the earlier did."""
    fn = _SUBGOALS[task_id]
    raw = fn(params, log)
    out, ok = [], True
    for name, done, critical in raw:
        ok = ok and bool(done)
        out.append(Subgoal(name, ok, critical))
    return out


def partial_credit(goals: list[Subgoal]) -> float:
    return sum(g.done for g in goals) / len(goals) if goals else 0.0


def _sg_pick_place(target: str, zone: str | None, arm: str | None):
    def fn(params, log):
        held = grasped_objects(log)
        any_held = any(target in v for v in held.values())
        goals = []
        if arm is not None:
            goals.append(("right arm used" if arm == "right" else "left arm used",
                          active_arm(log) == arm, True))
        goals += [("grasped " + target, any_held, arm is None),
                  ("lifted " + target, lifted_object(log) == target, False)]
        if zone is not None:
            goals.append((f"{target} in {zone}", in_zone(log, target, zone), arm is not None))
        goals.append(("released", released(log, target), False))
        return goals
    return fn


def _sg_color(params, log):
    return _sg_pick_place(params["target"], "zone", None)(params, log)


def _sg_arm(params, log):
    return _sg_pick_place("cube", params["zone"], params["arm"])(params, log)


def _sg_stack(params, log):
    top, base = params["target"], params["base"]
    pt, pb = log.obj[-1, log.obj_index(top)], log.obj[-1, log.obj_index(base)]
    on = bool(np.linalg.norm(pt[:2] - pb[:2]) < CUBE and abs(pt[2] - pb[2] - 2 * CUBE) < 0.008)
    return [("grasped " + top, any(top in v for v in grasped_objects(log).values()), True),
            ("lifted " + top, lifted_object(log) == top, False),
            (f"{top} on {base}", on, False), ("released", released(log, top), False)]


def _sg_rotate(params, log):
    ang = rotation_angle_deg(log, "bar")
    return [("grasped bar", bool(log.grasp[:, :, 0].any()), False),
            ("lifted bar", lifted_object(log) == "bar", False),
            (f"turned {params['direction']}", abs(ang - params["angle_deg"]) < 25, True),
            ("put down and released", bool(log.obj[-1, 0, 2] < CUBE * 1.5) and released(log, "bar"),
             False)]


def _sg_approach(params, log):
    direction = approach_direction(log, "block")
    return [(f"approached from {params['approach']}", direction == params["approach"], True),
            ("grasped block", direction is not None, False),
            ("lifted block", lifted_object(log) == "block", False)]


def _sg_pose(params, log):
    want = params["pose"]
    j = log.obj_index("bar")
    rest_z = 0.05 if want == "upright" else CUBE
    p = log.obj[-1, j]
    return [("grasped bar", bool(log.grasp[:, :, j].any()), False),
            ("lifted bar", lifted_object(log) == "bar", False),
            ("bar in zone", bool(np.linalg.norm(p[:2] - log.zones["zone"]) < 0.055), False),
            (f"bar {want}", final_pose(log, "bar") == want and abs(p[2] - rest_z) < 0.008, True),
            ("released", released(log, "bar"), False)]


_SUBGOALS = {"FineVLA-Color-v1": _sg_color, "FineVLA-Arm-v1": _sg_arm,
             "FineVLA-Stack-v1": _sg_stack, "FineVLA-Rotate-v1": _sg_rotate,
             "FineVLA-Approach-v1": _sg_approach, "FineVLA-Pose-v1": _sg_pose}


def detect_factors(task_id: str, log: SimLog) -> dict:
    """Every detector's answer for a rollout (what ground truth is compared against)."""
    out = {"lifted_object": lifted_object(log), "active_arm": active_arm(log),
           "moved_arms": moved_arms(log)}
    if task_id == "FineVLA-Approach-v1":
        out["approach_direction"] = approach_direction(log, "block")
    if task_id == "FineVLA-Rotate-v1":
        out["rotation_angle_deg"] = rotation_angle_deg(log, "bar")
    if task_id == "FineVLA-Pose-v1":
        out["final_pose"] = final_pose(log, "bar")
    out["grasp_attempts"] = grasp_attempts(log)
    return out


def grasp_attempts(log: SimLog) -> int:
    """Gripper closings of the active arm (from the commanded target); grasp onsets if absent."""
    if log.grip_cmd is not None:
        arm = active_arm(log)
        a = log.arms.index(arm) if arm in log.arms else 0
        closed = (log.grip_cmd[:, a] < 0.02).astype(int)
        return int((np.diff(np.concatenate([[0], closed])) == 1).sum())
    held = log.grasp.any(axis=(1, 2)).astype(int)
    return int((np.diff(np.concatenate([[0], held])) == 1).sum())
