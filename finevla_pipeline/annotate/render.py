"""Skeleton steps (:class:`~.kinematic.KStep`) to schema steps: short literal text + slots.

Used for the kinematic drafts themselves and for the hybrid prompt's fixed step list.
"""

from __future__ import annotations

from typing import Any

from finevla_pipeline.annotate.kinematic import KStep, is_body_part
from finevla_pipeline.annotate.schema import Draft, Step

_ACTOR_SLOT = {"left": "left_arm", "right": "right_arm"}
_AXIS_TEXT = {"vertical": "the vertical axis", "forward": "the forward axis",
              "lateral": "the left-right axis"}
_SLOT_PRIMITIVE = {"open": "other", "close": "other"}  # an empty hand: no grasp, no release


def _limbs(actors: tuple[str, ...]) -> tuple[str, ...]:
    return tuple(a for a in actors if not is_body_part(a))


def actor_slot(actors: tuple[str, ...]) -> str | None:
    """The schema's actor value for the arms among ``actors`` (None: only a head/torso)."""
    limbs = _limbs(actors)
    if len(limbs) > 1:
        return "both_arms"
    if not limbs:
        return None
    return _ACTOR_SLOT.get(limbs[0], "arm")


def _limb_text(a: str) -> str:
    if a in _ACTOR_SLOT:
        return f"the {a} arm"
    return "the arm" if a == "main" else f"the {a.replace('_', ' ')} arm"


def actor_text(actors: tuple[str, ...]) -> str:
    """Who acts, in words: arms first ("both arms" for two), then any head or torso."""
    limbs = _limbs(actors)
    parts = ["both arms"] if len(limbs) > 1 else [_limb_text(a) for a in limbs]
    parts += [f"the {a.replace('_', ' ')}" for a in actors if is_body_part(a)]
    return " and ".join(parts)


def plural_actor(actors: tuple[str, ...]) -> bool:
    """Does the subject take a plural verb ("both arms move", "the arm and the head move")?"""
    return len(actors) > 1


def _dirs(words: tuple[str, ...]) -> str:
    return " and ".join(words)


def _verb(singular: str, plural: bool) -> str:
    """Third person singular -> plural for the verbs used here ("moves" -> "move")."""
    if not plural:
        return singular
    out = []
    for w in singular.split(" "):
        if w.endswith(("shes", "ches", "sses")):
            w = w[:-2]
        elif w.endswith("s") and w not in ("its", "as"):
            w = w[:-1]
        out.append({"its": "their"}.get(w, w))
    return " ".join(out)


def _effector(s: KStep, plural: bool) -> str:
    return _verb("its", plural) + " " + (s.effector + "s" if plural and len(_limbs(s.actors)) > 1
                                         else s.effector)


def _event_text(s: KStep, obj: str, pl: bool) -> str:
    eff = _effector(s, pl)
    p = s.primitive
    if p == "grasp":
        return f"{_verb('closes', pl)} {eff} around {obj}" + (
            f" again (attempt {s.attempt})" if s.retry else "")
    if p == "close":
        return f"{_verb('closes', pl)} {eff}"
    if p == "open":
        return f"{_verb('opens', pl)} {eff}"
    if s.failure == "missed_grasp":
        return f"{_verb('opens', pl)} {eff} again; the grasp of {obj} did not hold"
    return f"{_verb('opens', pl)} {eff} and {_verb('lets', pl)} go of {obj}"


def _motion_text(s: KStep, obj: str, way: str, pl: bool) -> str:
    p, held = s.primitive, s.gripper_state == "closed"
    if p == "approach":
        txt = f"{_verb('moves', pl)}{way} toward {obj}"
        return txt + (f", coming in moving {s.approach} for the final approach"
                      if s.approach else "")
    if p == "place":
        if not way and held:  # joint-only: no direction words, but it sets the object down
            return f"{_verb('places', pl)} {obj}"
        verb = _verb("lowers and places", pl)
        return f"{verb} {obj}{way}" if held else f"{verb}{way}"
    if p in ("lift", "move"):
        verb = _verb({"lift": "lifts", "move": "moves"}[p], pl)
        return f"{verb} {obj}{way}" if held else f"{verb}{way}"
    if p == "rotate":
        return f"{_verb('turns', pl)} {obj}{way}" if held else f"{_verb('turns', pl)}{way}"
    if p == "retreat":
        return f"{_verb('moves', pl)}{way} away from {obj}"
    if p == "push":
        return f"{_verb('pushes', pl)} {obj}{way}"
    return f"{_verb(p + 's', pl)}{way}"


def step_text(s: KStep) -> str:
    """One literal sentence; only facts present on ``s`` appear."""
    who, pl = actor_text(s.actors), plural_actor(s.actors)
    obj = f"the {s.target}" if s.target else "the object"
    ext = f" about {round(s.extent_m * 100)} cm" if s.extent_m and s.translation else ""
    way = f" {_dirs(s.translation)}{ext}" if s.translation else ""
    if s.primitive in ("grasp", "release", "open", "close"):
        txt = f"{who} {_event_text(s, obj, pl)}"
    else:
        txt = f"{who} {_motion_text(s, obj, way, pl)}"
    if s.onto:
        txt += f" on top of the {s.onto}"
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
        "action_sequence": {"primitive": _SLOT_PRIMITIVE.get(s.primitive, s.primitive),
                            "step_order": order},
    }
    actor = actor_slot(s.actors)
    if actor:
        slots["active_actor"] = {"actor": actor}
    if s.gripper_state:
        slots["action_sequence"]["gripper_state"] = s.gripper_state
    if s.coordination:
        slots.setdefault("active_actor", {})["coordination"] = s.coordination
    if s.target:
        slots["target_object"] = {"category": s.target}
    if s.onto:
        slots["final_configuration"] = {"relation": f"on top of the {s.onto}"}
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
    body = {"base": s.base} if s.base else {}
    moving = [a.replace("_", " ") for a in s.actors if is_body_part(a)]
    if moving:
        body["torso"] = " and ".join(moving) + " moving"
    if body:
        slots["body_motion"] = body
    return slots


def skeleton_draft(episode_id: str, steps: list[KStep]) -> Draft:
    return Draft(episode_id, tuple(
        Step(step_text(s), step_slots(s, i + 1), s.start_s, s.end_s)
        for i, s in enumerate(steps)))


def skeleton_lines(steps: list[KStep]) -> str:
    """The hybrid prompt's fixed step list: one line per step with its time span and facts."""
    lines = []
    for i, s in enumerate(steps, start=1):
        who = actor_slot(s.actors) or "+".join(s.actors)
        facts = [f"primitive={s.primitive}", f"actor={who}"]
        if s.empty:
            facts.append("nothing in hand")
        if s.onto:
            facts.append(f"onto={s.onto}")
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
