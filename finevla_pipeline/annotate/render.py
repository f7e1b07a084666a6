"""Skeleton steps (:class:`~.kinematic.KStep`) to schema steps: short literal text + slots.

Used for the kinematic drafts themselves and for the hybrid prompt's fixed step list.
"""

from __future__ import annotations

from typing import Any

from finevla_pipeline.annotate.kinematic import KStep
from finevla_pipeline.annotate.schema import Draft, Step

_ACTOR_SLOT = {"left": "left_arm", "right": "right_arm"}
_AXIS_TEXT = {"vertical": "the vertical axis", "forward": "the forward axis",
              "lateral": "the left-right axis"}


def actor_slot(actors: tuple[str, ...]) -> str:
    if len(actors) > 1:
        return "both_arms"
    return _ACTOR_SLOT.get(actors[0], "arm")


def actor_text(actors: tuple[str, ...]) -> str:
    if len(actors) > 1:
        return "both arms"
    a = actors[0]
    if a in _ACTOR_SLOT:
        return f"the {a} arm"
    return "the arm" if a == "main" else f"the {a.replace('_', ' ')} arm"


def _dirs(words: tuple[str, ...]) -> str:
    return " and ".join(words)


def step_text(s: KStep) -> str:
    """One literal sentence; only facts present on ``s`` appear."""
    who = actor_text(s.actors)
    obj = f"the {s.target}" if s.target else "the object"
    ext = f" about {round(s.extent_m * 100)} cm" if s.extent_m and s.translation else ""
    way = f" {_dirs(s.translation)}{ext}" if s.translation else ""
    p = s.primitive
    if p == "approach":
        txt = f"{who} moves{way} toward {obj}"
        if s.approach:
            txt += f", coming in moving {s.approach} for the final approach"
    elif p == "grasp":
        txt = f"{who} closes its {s.effector} on {obj}"
        if s.retry:
            txt += f" again (attempt {s.attempt})"
    elif p == "release":
        txt = f"{who} opens its {s.effector} and lets go of {obj}"
        if s.empty:
            txt = f"{who} opens its {s.effector}"
        elif s.failure == "missed_grasp":
            txt = f"{who} opens its {s.effector} again; the grasp of {obj} did not hold"
    elif p in ("lift", "place", "move"):
        verb = {"lift": "lifts", "place": "lowers and places", "move": "moves"}[p]
        txt = f"{who} {verb} {obj}{way}" if s.gripper_state == "closed" else f"{who} {verb}{way}"
    elif p == "retreat":
        txt = f"{who} moves{way} away from {obj}"
    elif p == "push":
        txt = f"{who} pushes {obj}{way}"
    else:
        txt = f"{who} {p}s{way}"
    if s.rotation_direction:
        axis = _AXIS_TEXT[s.rotation_axis or "vertical"]
        txt += (f", rotating {s.rotation_direction} about {axis}"
                f" by about {round(s.rotation_deg or 0)} degrees")
    if s.coordination:
        txt += f" ({s.coordination.replace('_', '-')} coordination)"
    if s.base == "moving":
        txt += ", while the base moves"
    return txt[0].upper() + txt[1:] + "."


def step_slots(s: KStep, order: int) -> dict[str, dict[str, Any]]:
    slots: dict[str, dict[str, Any]] = {
        "action_sequence": {"primitive": s.primitive, "step_order": order},
        "active_actor": {"actor": actor_slot(s.actors)},
    }
    if s.gripper_state:
        slots["action_sequence"]["gripper_state"] = s.gripper_state
    if s.coordination:
        slots["active_actor"]["coordination"] = s.coordination
    if s.target:
        slots["target_object"] = {"category": s.target}
    traj: dict[str, Any] = {}
    if s.translation:
        traj["translation_direction"] = list(s.translation)
        traj["extent_m"] = s.extent_m
    if s.rotation_direction:
        traj.update(rotation_direction=s.rotation_direction, rotation_axis=s.rotation_axis,
                    rotation_angle_deg=s.rotation_deg)
    if traj:
        slots["trajectory_orientation"] = traj
    if s.approach:
        slots["contact_approach"] = {"approach_direction": s.approach}
    if s.retry or s.failure:
        fr: dict[str, Any] = {"retry": s.retry}
        if s.attempt:
            fr["attempt"] = s.attempt
        if s.failure:
            fr["failure_type"] = s.failure
        slots["failure_recovery"] = fr
    if s.base:
        slots["body_motion"] = {"base": s.base}
    return slots


def skeleton_draft(episode_id: str, steps: list[KStep]) -> Draft:
    return Draft(episode_id, tuple(
        Step(step_text(s), step_slots(s, i + 1), s.start_s, s.end_s)
        for i, s in enumerate(steps)))


def skeleton_lines(steps: list[KStep]) -> str:
    """The hybrid prompt's fixed step list: one line per step with its time span and facts."""
    lines = []
    for i, s in enumerate(steps, start=1):
        facts = [f"primitive={s.primitive}", f"actor={actor_slot(s.actors)}"]
        if s.translation:
            facts.append(f"translation={'+'.join(s.translation)} ({s.extent_m:.2f} m)")
        if s.rotation_direction:
            facts.append(f"rotation={s.rotation_direction} about {s.rotation_axis} "
                         f"{round(s.rotation_deg or 0)} deg")
        if s.approach:
            facts.append(f"approach=moving {s.approach}")
        if s.retry:
            facts.append(f"retry attempt {s.attempt}")
        if s.failure:
            facts.append(f"failure={s.failure}")
        lines.append(f"Step{i}: {s.start_s:.2f}s-{s.end_s:.2f}s; " + "; ".join(facts))
    return "\n".join(lines)
