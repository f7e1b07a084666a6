# ruff: noqa: C408  (the GT fact tables read best as keyword dicts)
"""Ground-truth episodes in the exact layout of ``finevla_policy.sim.facts`` (one per kind
of factor the suite varies), for the oracle's mutation test and the label-accuracy tests."""

from __future__ import annotations

import json
from typing import Any

FPS = 10
OBJECTS = {"red_cube": ("cube", "red", "cube"), "blue_cube": ("cube", "blue", "cube"),
           "cube": ("cube", "red", "cube"), "block": ("block", "yellow", "upright square prism"),
           "bar": ("bar", "wood with a red tip", "rectangular bar")}


def facts(name, arm="main", *, target="red_cube", dirs="stationary", extent=0.0, yaw=0.0,
          grip="open", approach="n/a", contact="none", relation="on the table", held=False,
          failure="none", attempt=1, pose="yaw 0 deg", spatial="in front of the robot"):
    cat, colour, shape = OBJECTS[target]
    rot = "none" if abs(yaw) < 10 else ("counter-clockwise" if yaw > 0 else "clockwise")
    return {
        "action_sequence": {"primitive": name, "gripper_state": grip},
        "active_actor": {"arm": {"left": "left arm", "right": "right arm"}.get(arm,
                                                                                "single arm")},
        "target_object": {"category": cat, "colour": colour, "shape": shape,
                          "spatial_reference": spatial},
        "contact_approach": {"approach_direction": approach, "contact_region": contact},
        "trajectory_orientation": {"translation_direction": dirs, "extent_m": extent,
                                   "rotation_direction": rot, "rotation_angle_deg": yaw},
        "failure_recovery": {"failure_type": failure, "retry": failure != "none" or attempt > 1,
                             "attempt_count": attempt},
        "final_configuration": {"relation": relation, "pose": pose,
                                "attachment": "held in the gripper" if held else "free"},
    }


SIDE = "side faces, near the top"


def pick_place(zone="inside the green zone", approach="from above", carry="backward "
               "(toward the robot) and left", yaw=50.0, retry=False):
    """(name, start, end, facts kwargs): approach, grasp, lift, carry, lower, release."""
    down = "right" if approach == "from the left side" else "down"
    spec = [("approach", 0, 10, dict(dirs="down and forward and right", extent=0.15, yaw=yaw,
                                     approach=approach)),
            ("descend", 10, 15, dict(dirs=down, extent=0.05, approach=approach)),
            ("grasp", 15, 20, dict(grip="closing", contact=SIDE, held=True, approach=approach))]
    t = 20
    if retry:
        spec += [("retry", 20, 28, dict(dirs="up", extent=0.08, grip="opening",
                                        failure="missed grasp")),
                 ("descend", 28, 33, dict(dirs="down", extent=0.08, approach=approach,
                                          attempt=2)),
                 ("grasp", 33, 38, dict(grip="closing", contact=SIDE, held=True, attempt=2))]
        t = 38
    spec += [("lift", t, t + 5, dict(dirs="up", extent=0.08, grip="closed", contact=SIDE,
                                     held=True, relation="lifted in the air")),
             ("transport", t + 5, t + 15, dict(dirs=f"up and {carry}", extent=0.22,
                                               grip="closed", contact=SIDE, held=True,
                                               relation="lifted in the air")),
             ("lower", t + 15, t + 23, dict(dirs="down", extent=0.09, grip="closed",
                                            contact=SIDE, held=True, relation=zone)),
             ("release", t + 23, t + 29, dict(grip="opening", relation=zone)),
             ("retreat", t + 29, t + 34, dict(dirs="up", extent=0.08, relation=zone))]
    return spec


def rotate(yaw=-90.0):
    return [("approach", 0, 10, dict(dirs="down and forward", extent=0.12, approach="from above")),
            ("grasp", 10, 15, dict(grip="closing", contact=SIDE, held=True)),
            ("lift", 15, 20, dict(dirs="up", extent=0.06, grip="closed", held=True,
                                  relation="lifted in the air")),
            ("rotate", 20, 35, dict(grip="closed", yaw=yaw, held=True,
                                    relation="lifted in the air")),
            ("lower", 35, 40, dict(dirs="down", extent=0.06, grip="closed", held=True)),
            ("release", 40, 45, dict(grip="opening")),
            ("retreat", 45, 50, dict(dirs="up", extent=0.08))]


def row(spec, *, target="red_cube", arm="main", episode_index=0,
        objects=("red_cube", "blue_cube"), zones=("zone",), variant=None, labels=None):
    steps = [{"name": n, "arm": arm, "start": a, "end": b,
              "facts": facts(n, arm, target=target, **kw)} for n, a, b, kw in spec]
    return {"episode_id": f"sim/{episode_index}", "episode_index": episode_index,
            "fps": FPS, "steps": json.dumps(steps), "objects": list(objects),
            "scene": json.dumps({"zones": {z: [0, 0] for z in zones}}), "variant": variant,
            "labels": json.dumps(labels or {"target_object": target, "active_arm": arm}),
            "retry": any(n == "retry" for n, *_ in spec)}


def scenes() -> dict[str, dict[str, Any]]:
    """One GT row per factor the suite varies (colour, approach, rotation, stack, arm,
    retry)."""
    left_zone = [(n, a, b, {**kw, "relation": kw.get("relation", "on the table")
                            .replace("green", "left")}) for n, a, b, kw in
                 pick_place(carry="forward and left")]
    right_zone = [(n, a, b, {**kw, "relation": kw.get("relation", "on the table")
                             .replace("green", "right")}) for n, a, b, kw in
                  pick_place(carry="forward and right", yaw=-40.0)]
    return {
        "colour_red": row(pick_place(), variant="red"),
        "colour_blue": row(pick_place(carry="backward (toward the robot) and right", yaw=-35.0),
                           target="blue_cube", variant="blue"),
        "retry_red": row(pick_place(retry=True), variant="red"),
        "stack_red_on_blue": row(pick_place(zone="on top of the blue cube", carry="left"),
                                 variant="red_on_blue"),
        "stack_blue_on_red": row(pick_place(zone="on top of the red cube", carry="right"),
                                 target="blue_cube", variant="blue_on_red"),
        "approach_left": row(pick_place(approach="from the left side")[:4], target="block",
                             objects=("block",), variant="left"),
        "rotate_cw": row(rotate(-90.0), target="bar", objects=("bar",), variant="cw"),
        "rotate_ccw": row(rotate(90.0), target="bar", objects=("bar",), variant="ccw"),
        "arm_left": row(left_zone, target="cube", arm="left", objects=("cube",),
                        zones=("left_zone", "right_zone"), variant="left"),
        "arm_right": row(right_zone, target="cube", arm="right", objects=("cube",),
                         zones=("left_zone", "right_zone"), variant="right"),
    }
