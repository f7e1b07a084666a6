"""Per-task demo programs: the ordered steps each task's scripted demo runs.

Each program reads the sim state when a phase starts (closed loop) and drives an
:class:`~finevla_policy.sim.scripted.Executor`. Step names are the ground truth's step
boundaries; step ``info`` carries what the facts need (attempt number, path, angles).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation

from finevla_policy.sim.scripted import (
    DOWN,
    Executor,
    Strategy,
    down_quat,
    grasp_yaw,
    yaw_of,
)

CUBE = 0.02
GRASP_DZ = 0.003  # TCP a little above the object's centre for top grasps
MAX_ATTEMPTS = 3
BLOCK_HALF_Z = 0.05  # the Approach task's block: 4 x 4 x 10 cm
POSE_HALF_LENGTH = 0.05  # the bar's half length: its centre height when standing upright


def _attempt_top_grasp(ex: Executor, st: Strategy, obj: str, *, symmetry: float,
                       grasp_z: float, miss: bool, attempt: int, miss_extra: float) -> bool:
    """Hover, descend, close; return whether the object is held."""
    u, arm = ex.u, st.arm
    pose = u.object_pose(obj)
    yaw = grasp_yaw(yaw_of(pose[3:]), symmetry, st.yaw_face, st.yaw_jitter_deg,
                    delta=math.radians(st.extra.get("turn_deg", 0.0)))
    q = down_quat(yaw)
    xy = pose[:2].copy()
    if miss:  # off along the TCP x axis (perpendicular to the fingers' closing direction)
        xy += (st.miss_offset + miss_extra) * np.array([math.cos(yaw), math.sin(yaw)])
    hover = np.array([*xy, grasp_z + st.pregrasp_height])
    ex.begin("approach", arm, attempt=attempt)
    ex.move(arm, hover, q, speed=st.speed, shape="arc" if st.path == "arc" else "line",
            peak=max(hover[2], ex.target[arm][2]) + 0.03)
    ex.begin("descend", arm, attempt=attempt)
    ex.move(arm, [*xy, grasp_z + (0.012 if miss else 0.0)], speed=0.5 * st.speed)
    ex.begin("grasp", arm, attempt=attempt)
    ex.set_grip(arm, True, st.grip_steps)
    held = u.is_grasping(arm, obj)
    if not held:
        ex.begin("retry", arm, attempt=attempt, failure="missed grasp")
        ex.set_grip(arm, False, 3)
        ex.move(arm, hover, speed=0.6 * st.speed)
    return held


def pick(ex: Executor, st: Strategy, obj: str, *, symmetry: float = math.pi / 2,
         grasp_z: float = CUBE + GRASP_DZ, miss_extra: float = 0.0) -> int:
    """Grasp ``obj`` from above; returns the number of attempts (0 = never held).

    A planned miss lands ``miss_offset + miss_extra`` off along the TCP x axis (for a bar,
    its long axis: ``miss_extra`` takes it past the end).
    """
    for attempt in range(1, MAX_ATTEMPTS + 1):
        if _attempt_top_grasp(ex, st, obj, symmetry=symmetry, grasp_z=grasp_z,
                              miss=st.retry and attempt == 1, attempt=attempt,
                              miss_extra=miss_extra):
            return attempt
    return 0


def transport_and_place(ex: Executor, st: Strategy, obj: str, place_xy, place_z: float) -> None:
    """Carry the held object to ``place_xy`` (object centre at ``place_z``) and let go."""
    u, arm = ex.u, st.arm
    off = ex.target[arm][:3] - u.object_pose(obj)[:3]  # grasp offset, TCP - object
    goal = np.array([place_xy[0] + off[0], place_xy[1] + off[1], place_z + off[2]])
    above = goal + np.array([0, 0, max(0.05, st.carry_height - goal[2])])
    cur = ex.target[arm][:3]
    ex.begin("lift", arm)
    if st.path == "lift_move_lower":
        ex.move(arm, [cur[0], cur[1], st.carry_height], speed=0.6 * st.speed)
        ex.begin("transport", arm, path="lift, move level, lower")
        ex.move(arm, above, speed=st.speed)
    elif st.path == "arc":
        ex.move(arm, [cur[0], cur[1], cur[2] + 0.04], speed=0.6 * st.speed)
        ex.begin("transport", arm, path="arc")
        ex.move(arm, above, speed=st.speed, shape="arc", peak=st.carry_height + 0.05)
    else:
        ex.move(arm, [cur[0], cur[1], cur[2] + 0.03], speed=0.6 * st.speed)
        ex.begin("transport", arm, path="diagonal")
        ex.move(arm, above, speed=st.speed)
    ex.begin("lower", arm)
    ex.move(arm, goal, speed=0.45 * st.speed)
    release_and_retreat(ex, st)


def release_and_retreat(ex: Executor, st: Strategy) -> None:
    arm = st.arm
    ex.begin("release", arm)
    ex.set_grip(arm, False, st.grip_steps)
    ex.begin("retreat", arm)
    up = ex.target[arm][:3] + np.array([0, 0, 0.08])
    ex.move(arm, up, speed=st.speed)
    ex.hold(2)


# -- task programs ------------------------------------------------------------------------
def run_color(ex: Executor, st: Strategy, params: dict) -> None:
    u = ex.u
    if pick(ex, st, params["target"]):
        transport_and_place(ex, st, params["target"], u.zone_xy("zone"), CUBE + 0.004)


def run_stack(ex: Executor, st: Strategy, params: dict) -> None:
    u = ex.u
    if pick(ex, st, params["target"]):
        base = u.object_pose(params["base"])
        transport_and_place(ex, st, params["target"], base[:2], base[2] + 2 * CUBE + 0.006)


def run_arm(ex: Executor, st: Strategy, params: dict) -> None:
    u = ex.u
    if pick(ex, st, "cube"):
        transport_and_place(ex, st, "cube", u.zone_xy(params["zone"]), CUBE + 0.004)


def run_rotate(ex: Executor, st: Strategy, params: dict) -> None:
    arm = st.arm
    delta = math.radians(params["angle_deg"])
    if not pick(ex, st, "bar", symmetry=math.pi, miss_extra=0.04):
        return
    cur = ex.target[arm]
    ex.begin("lift", arm)
    ex.move(arm, [cur[0], cur[1], cur[2] + 0.05 + 0.5 * st.pregrasp_height], speed=0.6 * st.speed)
    ex.begin("rotate", arm, angle_deg=params["angle_deg"])
    q = (Rotation.from_euler("z", delta) * Rotation.from_quat(ex.target[arm][3:])).as_quat()
    ex.move(arm, ex.target[arm][:3], q, speed=st.speed, ang_speed=1.0 + 0.6 * st.speed / 0.3)
    ex.begin("lower", arm)
    ex.move(arm, [cur[0], cur[1], cur[2] + 0.004], speed=0.45 * st.speed)
    release_and_retreat(ex, st)


def run_pose(ex: Executor, st: Strategy, params: dict) -> None:
    """Pick the bar from above, carry it to the zone, stand it up on an end or lay it flat.

    Standing it up turns the hand 90 deg about the fingers' closing axis after the lift, so
    the TCP points along -y (horizontal) and the bar's long axis is vertical; the bar is then
    lowered until its lower end is just above the table, released, and the hand backs off
    along its own axis before rising.
    """
    u, arm = ex.u, st.arm
    upright = params["pose"] == "upright"
    if not pick(ex, st, "bar", symmetry=math.pi, miss_extra=0.04):
        return
    cur = ex.target[arm][:3].copy()
    ex.begin("lift", arm)
    lift_z = st.carry_height if st.path == "lift_move_lower" else cur[2] + 0.08
    ex.move(arm, [cur[0], cur[1], max(lift_z, cur[2] + 0.08)], speed=0.6 * st.speed)
    if upright:
        ex.begin("tilt", arm, pose="upright")
        rot = Rotation.from_quat(ex.target[arm][3:])
        # about the fingers' closing axis, the way that leaves the hand pointing along -y
        sign = -1.0 if rot.apply([1.0, 0.0, 0.0])[1] > 0 else 1.0
        q = (rot * Rotation.from_euler("y", sign * math.pi / 2)).as_quat()
        ex.move(arm, ex.target[arm][:3], q, speed=st.speed, ang_speed=1.0 + 0.6 * st.speed / 0.3)
    off = ex.target[arm][:3] - u.object_pose("bar")[:3]  # TCP - bar centre, after the tilt
    zone = u.zone_xy("zone")
    rest_z = POSE_HALF_LENGTH if upright else CUBE
    goal = np.array([zone[0] + off[0], zone[1] + off[1], rest_z + 0.004 + off[2]])
    above = goal + np.array([0, 0, max(0.05, st.carry_height - goal[2])])
    ex.begin("transport", arm, path={"lift_move_lower": "lift, move level, lower",
                                     "arc": "arc", "diagonal": "diagonal"}[st.path])
    if st.path == "arc":
        ex.move(arm, above, speed=st.speed, shape="arc", peak=st.carry_height + 0.05)
    else:
        ex.move(arm, above, speed=st.speed)
    ex.begin("lower", arm)
    ex.move(arm, goal, speed=0.45 * st.speed)
    ex.begin("release", arm)
    ex.set_grip(arm, False, st.grip_steps)
    ex.begin("retreat", arm)
    if upright:  # back off along the hand's axis first: the fingers straddle the bar
        back = Rotation.from_quat(ex.target[arm][3:]).apply([0.0, 0.0, -0.06])
        ex.move(arm, ex.target[arm][:3] + back, speed=0.6 * st.speed)
    ex.move(arm, ex.target[arm][:3] + np.array([0, 0, 0.08]), speed=st.speed)
    ex.hold(2)


def run_approach(ex: Executor, st: Strategy, params: dict) -> None:
    if params["approach"] == "top":
        if pick(ex, st, "block", grasp_z=2 * BLOCK_HALF_Z - 0.015):
            _lift_and_hold(ex, st)
        return
    for attempt in range(1, MAX_ATTEMPTS + 1):
        if _side_grasp(ex, st, attempt, miss=st.retry and attempt == 1):
            _lift_and_hold(ex, st)
            return


def _side_quat(block_yaw: float, jitter_deg: float) -> np.ndarray:
    """TCP z along -y (moving in from the left), fingers closing along x, hand upright."""
    m = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0]])  # columns x,y,z
    yaw = block_yaw - math.pi / 2 * round(block_yaw / (math.pi / 2)) + math.radians(jitter_deg)
    return (Rotation.from_euler("z", yaw) * Rotation.from_matrix(m)).as_quat()


def _side_grasp(ex: Executor, st: Strategy, attempt: int, miss: bool) -> bool:
    u, arm = ex.u, st.arm
    pose = u.object_pose("block")
    q = _side_quat(yaw_of(pose[3:]), st.yaw_jitter_deg)
    z_axis = Rotation.from_quat(q).apply([0, 0, 1])
    grasp = pose[:3] + np.array([0, 0, 0.015])
    if miss:
        grasp = grasp + np.array([0, 0, 0.055])  # closes above the block's top
    standoff = grasp - z_axis * (0.06 + st.pregrasp_height * 0.6)
    high = standoff + np.array([0, 0, 0.12])
    ex.begin("approach", arm, attempt=attempt, side="left")
    ex.move(arm, high, q, speed=st.speed, ang_speed=1.4)
    ex.move(arm, standoff, speed=0.7 * st.speed)
    ex.begin("descend", arm, attempt=attempt, side="left")  # the horizontal insertion
    ex.move(arm, grasp + z_axis * 0.012, speed=0.45 * st.speed)
    ex.begin("grasp", arm, attempt=attempt)
    ex.set_grip(arm, True, st.grip_steps)
    held = u.is_grasping(arm, "block")
    if not held:
        ex.begin("retry", arm, attempt=attempt, failure="missed grasp")
        ex.set_grip(arm, False, 3)
        ex.move(arm, standoff, speed=0.6 * st.speed)
    return held


def _lift_and_hold(ex: Executor, st: Strategy) -> None:
    arm = st.arm
    ex.begin("lift", arm)
    ex.move(arm, ex.target[arm][:3] + np.array([0, 0, 0.1]), speed=0.6 * st.speed)
    ex.begin("hold", arm)
    ex.hold(4)
    ex.finish()


PROGRAMS = {"FineVLA-Color-v1": run_color, "FineVLA-Stack-v1": run_stack,
            "FineVLA-Arm-v1": run_arm, "FineVLA-Rotate-v1": run_rotate,
            "FineVLA-Approach-v1": run_approach, "FineVLA-Pose-v1": run_pose}

__all__ = ["DOWN", "PROGRAMS"]
