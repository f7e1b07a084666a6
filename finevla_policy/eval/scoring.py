"""Score one rollout: ordered subgoals with proportional credit, and whether the
language-specified factor was followed (the right colour / side / direction / arm / pose).

Everything is read from the sim state (:class:`~finevla_policy.sim.detectors.SimLog`), never
from the instruction, so a policy that ignores language gets no credit for the factor.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from finevla_policy.sim import detectors as det
from finevla_policy.sim.detectors import SimLog
from finevla_policy.sim.tasks import Variant

ROTATION_MIN_DEG = 45.0  # a turn counts as "in the named direction" past this angle


@dataclass(frozen=True)
class Score:
    subgoals: list[tuple[str, bool, bool]]  # (name, done, language-critical)
    credit: float
    critical_done: bool
    followed: bool
    reading: str


def factor_reading(task_id: str, variant: Variant, log: SimLog) -> tuple[bool, str]:
    """(followed, what the detector read) for the variant's factor."""
    p = variant.params
    if task_id in ("FineVLA-Color-v1", "FineVLA-Stack-v1"):
        got = det.lifted_object(log)
        return got == p["target"], str(got)
    if task_id == "FineVLA-Approach-v1":
        got = det.approach_direction(log, "block")
        return got == p["approach"], str(got)
    if task_id == "FineVLA-Rotate-v1":
        ang = det.rotation_angle_deg(log, "bar")
        ok = bool(np.sign(ang) == np.sign(p["angle_deg"]) and abs(ang) >= ROTATION_MIN_DEG)
        return ok, f"{ang:.1f}"
    if task_id == "FineVLA-Pose-v1":
        got = det.final_pose(log, "bar") if det.lifted_object(log) == "bar" else "not lifted"
        return got == p["pose"], got
    if task_id == "FineVLA-Arm-v1":
        return _arm_reading(p, log)
    raise KeyError(f"no factor reading for task {task_id!r}")


def _arm_reading(p: dict, log: SimLog) -> tuple[bool, str]:
    """The arm that grasped the cube and the zone the cube ended nearest (if it moved)."""
    arm = det.active_arm(log)
    cube = log.obj[:, log.obj_index("cube")]
    moved = float(np.linalg.norm(cube[-1, :2] - cube[0, :2])) >= 0.05
    zone = None
    if moved and log.zones:
        zone = min(log.zones, key=lambda z: float(np.linalg.norm(cube[-1, :2] - log.zones[z])))
    return arm == p["arm"] and zone == p["zone"], f"{arm}->{zone}"


def score_rollout(task_id: str, variant: Variant, log: SimLog) -> Score:
    goals = det.subgoals(task_id, dict(variant.params), log)
    followed, reading = factor_reading(task_id, variant, log)
    crit = [g for g in goals if g.critical]
    return Score(subgoals=[(g.name, g.done, g.critical) for g in goals],
                 credit=det.partial_credit(goals),
                 critical_done=bool(crit) and all(g.done for g in crit),
                 followed=bool(followed), reading=reading)
