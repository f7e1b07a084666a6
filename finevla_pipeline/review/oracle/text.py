"""The words a policy is trained on: every factor word of a step's text is judged.

The slot checks (:mod:`.checks`) read a step's slots first; a VLM that words the text over
the skeleton's slots could still write a wrong word. So the text is parsed on its own
(:func:`text_facts`): every direction word gets a role (an arm, a zone, an approach side, a
final-approach motion, a rotation axis, a tip pose, a spatial reference, else a motion
claim), every colour an object, every rotation word a direction. Then

* :func:`check_text_words` judges each of them against the ground truth: a motion word
  whose opposite the GT step has fails on any axis (a contradicted minor axis is still
  wrong), a rotation against the GT yaw, an arm, zone, approach side, tip pose or object
  that is not the GT's;
* :func:`check_text_against_slots` fails a step whose text disagrees with its own slots
  (a motion word opposite to the slots' own, another rotation direction, arm, approach
  or target colour).
"""

from __future__ import annotations

import re

import numpy as np
from scipy.spatial.transform import Rotation

from finevla_pipeline.review.oracle.checks import (
    StepCtx,
    bad_directions,
    check_rotation,
    recorded_track,
)
from finevla_pipeline.review.oracle.common import COLOURS, NOUN_ALIASES, NOUNS
from finevla_pipeline.review.oracle.draft import DStep
from finevla_pipeline.review.oracle.words import VALID_AXES, TextFacts, text_facts
from finevla_policy.vocab import APPROACH_MOVE, OPPOSITE, norm_rotation

__all__ = ["TextFacts", "check_text_against_slots", "check_text_words", "text_facts"]

_SIDE_OF = {"left": "right", "right": "left", "front": "backward", "back": "forward",
            "above": "down", "below": "up", "behind": "forward"}

# --------------------------------------------------------------------------- text vs GT


_AXIS_SIGN = {"forward": (0, 1), "backward": (0, -1), "left": (1, 1), "right": (1, -1),
              "up": (2, 1), "down": (2, -1)}
_ROT_AXIS = {"forward": 0, "lateral": 1, "left-right": 1, "vertical": 2}
MIN_RECORDED_M = 0.01  # a recorded travel against a claimed direction: wrong above this
MIN_RECORDED_DEG = 10.0  # a recorded turn against a claimed rotation: wrong above this


def _track(c: StepCtx) -> np.ndarray | None:
    """The recorded TCP poses over the step's span (the GT arm's), when the GT has them."""
    return recorded_track(c)


def recorded_against(c: StepCtx, dirs: tuple[str, ...]) -> list[str]:
    """Claimed directions the recorded TCP travel over the step's span goes against."""
    tr = _track(c)
    if tr is None:
        return []
    d = tr[-1, :3] - tr[0, :3]
    return [f"{w} (recorded: {OPPOSITE[w]} {abs(d[i]) * 100:.0f} cm)" for w in dirs
            for i, sgn in [_AXIS_SIGN[w]] if d[i] * sgn <= -MIN_RECORDED_M]


def recorded_turn_against(c: StepCtx, rdir: str, axis: str) -> str | None:
    tr = _track(c)
    if tr is None or axis not in _ROT_AXIS or rdir not in ("clockwise", "counterclockwise"):
        return None
    rv = (Rotation.from_quat(tr[-1, 3:7]) * Rotation.from_quat(tr[0, 3:7]).inv()).as_rotvec()
    comp = float(np.degrees(rv[_ROT_AXIS[axis]])) * (1 if rdir == "counterclockwise" else -1)
    return None if comp > -MIN_RECORDED_DEG else (
        f"rotates {rdir} about the {axis} axis; the recorded turn is {abs(comp):.0f} degrees "
        "the other way")


def _check_motion(c: StepCtx, tf: TextFacts) -> None:
    if not tf.motion or not c.ctx:
        return
    dirs = tuple(dict.fromkeys(tf.motion))
    bad = bad_directions(dirs, tf.extent_m, c)
    bad += [b for b in recorded_against(c, dirs) if b.split()[0] not in
            {x.split()[0] for x in bad}]
    bad += [f"{w} (the verb says {OPPOSITE[w]})" for w in dirs
            if OPPOSITE[w] in tf.implied and OPPOSITE[w] not in dirs]
    if bad:
        c.fail("motion_direction", f"says it moves {', '.join(bad)}")
    else:
        c.out.ok("motion_direction")


def _check_rotation_words(c: StepCtx, tf: TextFacts) -> None:
    axes = [w for w, _ in tf.role("axis")]
    bad_axes = [w for w in axes if w not in VALID_AXES]
    if bad_axes:
        c.fail("motion_direction", f"rotates about the {bad_axes[0]} axis, which is no axis")
    if not tf.rotations:
        return
    if len(set(tf.rotations)) > 1:
        c.fail("motion_direction", "says both clockwise and counterclockwise")
        return
    axis = "vertical" if not axes or axes[0] == "vertical" else axes[0]
    axis = "lateral" if axis == "left-right" else axis
    rec = recorded_turn_against(c, norm_rotation(tf.rotations[0]) or "", axis)
    if rec:
        c.fail("motion_direction", rec)
    deg = re.search(r"(\d+(?:\.\d+)?)\s*degrees", c.d.text.lower())
    check_rotation(c, (norm_rotation(tf.rotations[0]), axis,
                       float(deg.group(1)) if deg else None))


def _check_arms(c: StepCtx, tf: TextFacts) -> None:
    arms = {w for w, _ in tf.role("arm")}
    if re.search(r"\bboth (?:arms|hands|grippers)", c.d.text.lower()):
        arms |= {"left", "right"}
    gt_arms = {g.arm for g in c.ctx}
    if arms and gt_arms and not arms <= gt_arms:
        c.fail("actor_identity", f"says the {' and '.join(sorted(arms))} arm; the ground "
               f"truth arm is {'/'.join(sorted(gt_arms))}")


def _gt_zone(c: StepCtx) -> str | None:
    for g in reversed(c.truth.steps):
        m = re.search(r"inside the (\w+) zone", g.relation.lower())
        if m:
            return m.group(1)
    return None


def _check_zones(c: StepCtx, tf: TextFacts) -> None:
    dest = _gt_zone(c)
    names = {z.split("_")[0] if z != "zone" else "green" for z in c.truth.zones}
    for w, _ in tf.role("zone"):
        if names and w not in names:
            c.fail("object_identity", f"names the {w} zone, which is not in the scene")
        elif dest and w != dest:
            c.fail("state_transition", f"names the {w} zone; the object goes into the {dest} "
                   "zone")


def _check_approach(c: StepCtx, tf: TextFacts) -> None:
    gt = {str(g.f("contact_approach", "approach_direction")) for g in c.truth.steps}
    moves = {APPROACH_MOVE[p] for p in gt if p in APPROACH_MOVE}
    if not moves:
        return
    claims = [w for w, _ in tf.role("approach_move")]
    claims += [_SIDE_OF[w] for w, _ in tf.role("approach_side") if w in _SIDE_OF]
    for w in claims:
        if w not in moves:
            c.fail("contact_region", f"comes in moving {w}; the ground truth approach moves "
                   f"{'/'.join(sorted(moves))}")


def _target_words(c: StepCtx) -> tuple[set[str], set[str]]:
    t = c.truth.target
    cols = set(re.findall(r"[a-z]+", str(t.get("colour", "")).lower()))
    nouns = NOUN_ALIASES.get(str(t.get("category", "")), {str(t.get("category", ""))})
    return cols | ({"wooden"} if "wood" in cols else set()), nouns


def _check_objects(c: StepCtx, tf: TextFacts) -> None:
    cols, nouns = _target_words(c)
    for col, noun in tf.objects:
        if noun == "zone" or noun not in nouns and noun not in {
                o.split("_")[-1] for o in c.truth.objects}:
            continue  # zones and unknown things: the object check judges them
        if noun in nouns and (col is None or col in cols):
            continue
        c.fail("object_identity", f"names the {' '.join(x for x in (col, noun) if x)}; the "
               f"ground truth object is the {c.truth.target_phrase()}")
    for w, pose in tf.role("tip"):
        if w not in cols:
            c.fail("object_identity", f"names a {w} tip; the object is the "
                   f"{c.truth.target_phrase()}")
        _check_tip_pose(c, pose)
    ref = str(c.truth.target.get("spatial_reference") or "").lower()
    for side, obj in tf.role("spatial"):
        if ref.startswith("to the") and f"to the {side} of the {obj}" != ref:
            c.fail("object_identity", f"puts the object to the {side} of the {obj}; the "
                   f"ground truth: {ref}")


def _check_tip_pose(c: StepCtx, pose: str | None) -> None:
    if pose is None:
        return
    poses = [str(g.f("final_configuration", "pose", "")) for g in c.own]
    gt = [p for p in poses if "tip" in p]
    if gt and not any(p.endswith(f"tip {pose}") for p in gt):
        c.fail("state_transition", f"ends with the tip {pose}; the ground truth: {gt[-1]}")


def check_text_words(c: StepCtx) -> None:
    """Every factor word of the step's text against the ground truth."""
    tf = c.d.words
    _check_motion(c, tf)
    _check_rotation_words(c, tf)
    _check_arms(c, tf)
    _check_zones(c, tf)
    _check_approach(c, tf)
    _check_objects(c, tf)


# --------------------------------------------------------------------------- text vs slots


def _slot_arms(d: DStep) -> set[str]:
    a = str(d.s("active_actor", "actor") or "")
    return {"left"} if a.startswith("left") else {"right"} if a.startswith("right") else \
        {"left", "right"} if a.startswith("both") else set()


def check_text_against_slots(c: StepCtx) -> None:
    """A step whose text says something its own slots do not."""
    d = c.d
    if not d.slots:
        return
    tf = d.words
    sdirs = set(d.dirs)
    extra = [w for w in tf.motion if w not in sdirs and OPPOSITE[w] in sdirs]
    if sdirs and extra:
        c.fail("motion_direction", f"text says {'/'.join(extra)}; its slots say "
               f"{'/'.join(d.dirs)}")
    srot = norm_rotation(d.s("trajectory_orientation", "rotation_direction"))
    if srot in ("clockwise", "counterclockwise") and tf.rotations and \
            any(norm_rotation(r) != srot for r in tf.rotations):
        c.fail("motion_direction", f"text says {tf.rotations[0]}; its slots say {srot}")
    tarms, sarms = {w for w, _ in tf.role("arm")}, _slot_arms(d)
    if tarms and sarms and not tarms <= sarms:
        c.fail("actor_identity", f"text names the {'/'.join(sorted(tarms))} arm; its slots "
               f"say {'/'.join(sorted(sarms))}")
    sapp = d.s("contact_approach", "approach_direction")
    tapp = [w for w, _ in tf.role("approach_move")]
    if sapp and tapp and tapp[0] != sapp:
        c.fail("contact_region", f"text comes in moving {tapp[0]}; its slots say {sapp}")
    _check_slot_target(c, tf)


def _check_slot_target(c: StepCtx, tf: TextFacts) -> None:
    cat = str(c.d.s("target_object", "category") or "").lower().split()
    scol = next((w for w in cat if w in COLOURS), None) or c.d.s("target_object", "colour")
    snoun = next((w for w in reversed(cat) if w in NOUNS), None)
    if not scol or not snoun:
        return
    for col, noun in tf.objects:
        if col and noun in NOUN_ALIASES.get(snoun, {snoun}) and col != scol:
            c.fail("object_identity", f"text names the {col} {noun}; its slots say the "
                   f"{scol} {snoun}")
