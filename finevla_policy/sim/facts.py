"""Ground-truth fine-grained facts of a scripted demo, in the ten dimensions of SPEC §5.

Everything here is measured from the demo's arrays (TCP and object poses at the step
boundaries) plus the strategy that produced it, so the facts describe what happened in the
sim, including a missed grasp and its retry.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from finevla_policy.sim.rollout import Demo

DIMENSIONS = (
    "action_sequence", "active_actor", "target_object", "initial_configuration",
    "final_configuration", "contact_approach", "trajectory_orientation",
    "object_interaction", "failure_recovery", "body_motion",
)

OBJECTS: dict[str, dict[str, str]] = {
    "red_cube": {"category": "cube", "colour": "red", "material": "rigid plastic",
                 "shape": "cube", "size": "4 cm"},
    "blue_cube": {"category": "cube", "colour": "blue", "material": "rigid plastic",
                  "shape": "cube", "size": "4 cm"},
    "cube": {"category": "cube", "colour": "red", "material": "rigid plastic",
             "shape": "cube", "size": "4 cm"},
    "block": {"category": "block", "colour": "yellow", "material": "rigid plastic",
              "shape": "upright square prism", "size": "4 x 4 x 10 cm"},
    "bar": {"category": "bar", "colour": "wood with a red tip", "material": "wood",
            "shape": "rectangular bar", "size": "10 x 4 x 4 cm"},
}

PRIMITIVES = {"approach": "reach", "descend": "descend to grasp", "grasp": "close gripper",
              "retry": "open gripper and back off", "lift": "lift", "transport": "carry",
              "lower": "lower", "release": "open gripper", "retreat": "retreat upward",
              "rotate": "rotate about the vertical", "hold": "hold",
              "tilt": "tilt the held object upright"}
GRIPPER_STATE = {"grasp": "closing", "release": "opening", "retry": "opening"}
HOLDING_STEPS = {"lift", "transport", "lower", "rotate", "hold", "tilt"}


def target_of(demo: Demo) -> str:
    p = demo.variant.params
    return p.get("target") or demo.object_names[0]


def direction_words(d: np.ndarray, eps: float = 0.01) -> str:
    """World displacement -> words in the robot frame (+x forward, +y left, +z up)."""
    parts = []
    if d[2] > eps:
        parts.append("up")
    elif d[2] < -eps:
        parts.append("down")
    if d[0] > eps:
        parts.append("forward")
    elif d[0] < -eps:
        parts.append("backward (toward the robot)")
    if d[1] > eps:
        parts.append("left")
    elif d[1] < -eps:
        parts.append("right")
    return " and ".join(parts) or "stationary"


def _yaw_deg(q) -> float:
    x, y, z, w = q
    return math.degrees(math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))


def _where(demo: Demo, obj: str, t: int) -> dict[str, Any]:
    j = demo.object_names.index(obj)
    p = demo.objects[t, j]
    held = bool(demo.log.grasp[t, :, j].any()) if demo.log is not None else False
    zones = demo.scene.get("zones", {})
    relation = "on the table"
    # centre height of the object resting on the table (the Pose task's bar may stand up)
    rest = 0.05 if demo.task.env_id == "FineVLA-Pose-v1" and _standing(p[3:]) else 0.02
    for z, xy in zones.items():
        if np.linalg.norm(p[:2] - np.asarray(xy)) < 0.055 and p[2] < rest + 0.012:
            relation = f"inside the {z.replace('_', ' ')}" if z != "zone" else "inside the green zone"
    for k, other in enumerate(demo.object_names):
        if other != obj:
            q = demo.objects[t, k]
            if np.linalg.norm(p[:2] - q[:2]) < 0.02 and p[2] - q[2] > 0.03:
                relation = f"on top of the {other.replace('_', ' ')}"
    pose = f"yaw {_yaw_deg(p[3:]):.0f} deg"
    if demo.task.env_id == "FineVLA-Pose-v1":  # the pose factor: standing or lying, tip side
        pose = _bar_pose_words(p[3:])
    return {"location_m": [round(float(v), 3) for v in p[:3]],
            "pose": pose,
            "attachment": "held in the gripper" if held else "free",
            "relation": "lifted in the air" if held and p[2] > rest + 0.03 else relation}


def _closing_heading_deg(q: np.ndarray) -> float:
    """Heading (deg, about the vertical) of the TCP's y axis, the fingers' closing axis."""
    from scipy.spatial.transform import Rotation

    y = Rotation.from_quat(q).apply([0.0, 1.0, 0.0])
    return math.degrees(math.atan2(y[1], y[0]))


ROTATION_AXES = ("forward", "lateral", "vertical")  # base frame x, y, z


def rotation_about_axis(q0: np.ndarray, q1: np.ndarray) -> tuple[str, float]:
    """The dominant axis of the TCP's rotation from ``q0`` to ``q1`` (base frame) and the
    signed angle about it (deg; positive = counterclockwise seen from the axis' positive
    end: from the front for ``forward``, from the left for ``lateral``, from above for
    ``vertical``)."""
    from scipy.spatial.transform import Rotation

    rv = (Rotation.from_quat(q1) * Rotation.from_quat(q0).inv()).as_rotvec()
    i = int(np.argmax(np.abs(rv)))
    return ROTATION_AXES[i], math.copysign(math.degrees(float(np.linalg.norm(rv))), rv[i])


def _rotation_facts(name: str, tcp0: np.ndarray, tcp1: np.ndarray, dyaw: float
                    ) -> dict[str, Any]:
    """Rotation of a step: the yaw (about the vertical, signed angle) for every step, except
    the Pose task's tilt, which turns about a horizontal axis: that axis, measured, the
    direction about it and the angle's magnitude."""
    def words(deg: float) -> str:
        return "none" if abs(deg) < 10 else ("counter-clockwise" if deg > 0 else "clockwise")

    if name != "tilt":
        return {"rotation_axis": "vertical", "rotation_direction": words(dyaw),
                "rotation_angle_deg": round(float(dyaw), 1)}
    axis, deg = rotation_about_axis(tcp0[3:], tcp1[3:])
    return {"rotation_axis": axis, "rotation_direction": words(deg),
            "rotation_angle_deg": round(abs(deg), 1),  # as before: the tilt's magnitude
            "rotation_description": "tilt about the horizontal closing axis (hand from "
                                    "pointing down to pointing right)"}


def _standing(q: np.ndarray) -> bool:
    from finevla_policy.sim.detectors import classify_pose

    return classify_pose(q) == "upright"


def _bar_pose_words(q: np.ndarray) -> str:
    """The bar's pose in words: standing upright (red tip up/down), lying flat, or tilted."""
    from scipy.spatial.transform import Rotation

    from finevla_policy.sim.detectors import classify_pose, long_axis_tilt_deg

    kind = classify_pose(q)
    tip = Rotation.from_quat(q).apply([1.0, 0.0, 0.0])  # the red tip is at the bar's +x end
    if kind == "upright":
        return "standing upright, red tip " + ("up" if tip[2] > 0 else "down")
    if kind == "lying":
        return f"lying flat, yaw {_yaw_deg(q):.0f} deg"
    return f"tilted {90 - long_axis_tilt_deg(q):.0f} deg from the table"


def _spatial_reference(demo: Demo, obj: str) -> str:
    j = demo.object_names.index(obj)
    p = demo.objects[0, j]
    for k, other in enumerate(demo.object_names):
        if other != obj:
            side = "left" if p[1] > demo.objects[0, k, 1] else "right"
            return f"to the {side} of the {other.replace('_', ' ')}"
    if demo.task.bimanual:
        return "between the two arms"
    return "in front of the robot"


def _arm_words(arm: str) -> str:
    return {"left": "left arm", "right": "right arm"}.get(arm, "single arm")


def _step_facts(demo: Demo, i: int) -> dict[str, Any]:
    m = demo.steps[i]
    a = demo.arms.index(m.arm)
    t0, t1 = m.start, max(m.start, m.end - 1)
    obj = target_of(demo)
    tcp0, tcp1 = demo.tcp[t0, a], demo.tcp[t1, a]
    disp = tcp1[:3] - tcp0[:3]
    # yaw of the fingers' closing axis, which stays level in every grasp of the suite (top,
    # side, tilted); the quaternion's Euler yaw is meaningless once the hand points
    # sideways (the side approach turned "counter-clockwise" into "clockwise")
    dyaw = (_closing_heading_deg(tcp1[3:]) - _closing_heading_deg(tcp0[3:]) + 180) % 360 - 180
    pose_task = demo.task.env_id == "FineVLA-Pose-v1"
    side = m.info.get("side")
    approach = "from the left side" if side == "left" else "from above"
    others = {}
    for k, other in enumerate(demo.object_names):
        if other != obj:
            moved = float(np.linalg.norm(demo.objects[t1, k, :3] - demo.objects[t0, k, :3]))
            others[other] = "displaced %.1f cm" % (100 * moved) if moved > 0.005 else "untouched"
    nxt = demo.steps[i + 1].name if i + 1 < len(demo.steps) else "end"
    return {
        "action_sequence": {"primitive": PRIMITIVES.get(m.name, m.name),
                            "gripper_state": GRIPPER_STATE.get(
                                m.name, "closed" if m.name in HOLDING_STEPS else "open"),
                            "step_order": i + 1, "transition": nxt},
        "active_actor": {"arm": _arm_words(m.arm), "end_effector": "parallel-jaw gripper",
                         "finger": "both fingers"},
        "target_object": {**OBJECTS[obj], "spatial_reference": _spatial_reference(demo, obj)},
        "initial_configuration": _where(demo, obj, t0),
        "final_configuration": _where(demo, obj, min(m.end, demo.length - 1)),
        "contact_approach": {
            "approach_direction": approach if m.name in ("approach", "descend", "grasp") else "n/a",
            "contact_region": ("side faces, middle height" if side == "left" else
                               "side faces, middle of the bar" if pose_task else "side faces, near the top")
            if m.name in ("grasp", *HOLDING_STEPS) else "none",
            "grasp_type": "parallel pinch" if m.name in ("grasp", *HOLDING_STEPS) else "none",
            "modality": "grasp" if m.name in ("grasp", *HOLDING_STEPS) else "free motion"},
        "trajectory_orientation": {
            "translation_direction": direction_words(disp),
            "path_shape": m.info.get("path", "arc" if m.name == "approach" and demo.strategy.path == "arc" else "straight"),
            "extent_m": round(float(np.linalg.norm(disp)), 3),
            **_rotation_facts(m.name, tcp0, tcp1, dyaw)},
        "object_interaction": {"non_target_objects": others or {"none": "no other objects"}},
        "failure_recovery": {"failure_type": m.info.get("failure", "none"),
                             "retry": m.name == "retry" or m.info.get("attempt", 1) > 1,
                             "attempt_count": int(m.info.get("attempt", 1)),
                             "slippage": False},
        "body_motion": {"base": "static", "torso": "none", "camera": "static"},
    }


def step_records(demo: Demo) -> list[dict[str, Any]]:
    """One record per step: name, arm, start/end frame (end exclusive), the ten dimensions."""
    return [{"name": m.name, "arm": m.arm, "start": int(m.start), "end": int(m.end),
             "facts": _step_facts(demo, i)} for i, m in enumerate(demo.steps)]


def episode_labels(demo: Demo) -> dict[str, Any]:
    """The variant's factor values as the script intended them (compare with detectors)."""
    p = demo.variant.params
    attempts = max([m.info.get("attempt", 1) for m in demo.steps] or [1])
    labels: dict[str, Any] = {"target_object": target_of(demo), "grasp_attempts": int(attempts),
                              "active_arm": p.get("arm", "main")}
    if "approach" in p:
        labels["approach_direction"] = p["approach"]
    if "angle_deg" in p:
        labels["rotation_angle_deg"] = float(p["angle_deg"])
    if "zone" in p:
        labels["zone"] = p["zone"]
    if "pose" in p:
        labels["final_pose"] = p["pose"]
    return labels
