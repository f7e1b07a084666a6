"""Minimal correction: right steps keep their wording, wrong steps are rewritten from the
GT facts of the steps they own (the signal annotator's literal wording), hallucinated steps
are dropped and missing events inserted."""

from __future__ import annotations

from dataclasses import dataclass

from finevla_pipeline.annotate.kinematic import KStep
from finevla_pipeline.annotate.render import step_slots, step_text
from finevla_pipeline.review.oracle.alignment import compatible
from finevla_pipeline.review.oracle.common import APPROACH_MOVE
from finevla_pipeline.review.oracle.findings import Finding, Judgement
from finevla_pipeline.review.oracle.truth import GTStep, Truth

__all__ = ["Correction", "correct", "gt_kstep", "render_gt_slots", "render_gt_step"]

_KPRIM = {"approach": "approach", "descend": "approach", "grasp": "grasp", "retry": "release",
          "lift": "lift", "transport": "move", "lower": "place", "release": "release",
          "retreat": "retreat", "rotate": "rotate", "tilt": "rotate", "hold": "hold"}




def gt_kstep(g: GTStep, truth: Truth) -> KStep:
    """The GT step as the signal annotator's step record (what its renderer words)."""
    fps = truth.fps
    dirs = g.dirs if g.extent >= 0.015 else ()
    rot = g.rotation if g.rotation in ("clockwise", "counterclockwise") else None
    tilt = _tilt_rotation(g)
    kprim = _KPRIM.get(g.name, "other" if g.name not in ("hold",) else "hold")
    return KStep(start=g.start, stop=g.end, start_s=g.start / fps, end_s=g.end / fps,
                 primitive=kprim, actors=(g.arm,), gripper_state=g.gripper,
                 translation=dirs if g.name != "retry" else (), extent_m=g.extent or None,
                 rotation_axis=tilt[0] if tilt else (
                     "vertical" if rot and g.name != "tilt" else None),
                 rotation_direction=tilt[1] if tilt else (rot if g.name != "tilt" else None),
                 rotation_deg=tilt[2] if tilt else (abs(g.yaw) if rot else None),
                 approach=APPROACH_MOVE.get(str(g.f("contact_approach", "approach_direction")))
                 if g.name == "descend" else None,
                 retry=g.name == "grasp" and g.attempt > 1,
                 attempt=g.attempt if g.attempt > 1 else None,
                 failure="missed_grasp" if g.name == "retry" else None,
                 target=truth.target_phrase() or None)


def _tilt_rotation(g: GTStep) -> tuple[str, str, float] | None:
    """(axis, direction, degrees) of a tilt step whose GT records its measured horizontal
    axis (generator >= 4); None for other steps and for older ground truth."""
    if g.name != "tilt":
        return None
    axis = g.f("trajectory_orientation", "rotation_axis")
    d = str(g.f("trajectory_orientation", "rotation_direction") or "")
    d = d.replace("counter-clockwise", "counterclockwise")
    if not axis or axis == "vertical" or d not in ("clockwise", "counterclockwise"):
        return None
    return str(axis), d, float(g.f("trajectory_orientation", "rotation_angle_deg") or 0.0)


def render_gt_slots(g: GTStep, truth: Truth, order: int) -> dict:
    """The signal annotator's slots for a GT step, with its span (seconds)."""
    ks = gt_kstep(g, truth)
    return {**step_slots(ks, order), "_span_s": [ks.start_s, (ks.stop - 1) / truth.fps]}


def render_gt_step(g: GTStep, truth: Truth) -> str:
    """One literal, egocentric sentence from a GT step's facts (the signal annotator's
    wording, with the GT's target name, contact region and end location added)."""
    dirs = g.dirs if g.extent >= 0.015 else ()
    txt = step_text(gt_kstep(g, truth)).rstrip(".")
    extra = ""
    if g.name == "grasp":
        cr = str(g.f("contact_approach", "contact_region", "") or "")
        if cr and cr != "none":
            extra += f", gripping its {cr.replace(',', '')}"
    elif g.name == "retry" and dirs:
        extra += (f", and backs off {' and '.join(dirs)} about {round(g.extent * 100)} cm "
                  "to try again")
    elif g.name == "tilt" and _tilt_rotation(g) is None:  # older GT: a phrase, no axis
        extra += f", {g.f('trajectory_orientation', 'rotation_direction')}"
    if g.name in ("lower", "release", "hold") and g.relation and g.relation not in (
            "on the table", "lifted in the air"):
        extra += f", {g.relation}" if g.name != "hold" else ""
    elif g.name in ("lift", "hold") and g.relation == "lifted in the air":
        extra += ", holding it in the air"
    return txt + extra + "."


# --------------------------------------------------------------------------- correction


@dataclass
class Correction:
    steps: list[str]
    notes: list[str]


def _mark_out_of_order(j: Judgement, bad: dict[int, list[Finding]]) -> None:
    """An episode-level order failure: the steps that are out of order are wrong."""
    if not any(f.dimension == "temporal_order" and f.step is None for f in j.findings):
        return
    gk_pos = {g.index: n for n, g in enumerate(j.truth.steps)}
    last = -1
    for a in j.aligned:
        pos = gk_pos[a.primary.index] if a.primary is not None else None
        if pos is not None and pos < last:
            bad.setdefault(a.step.index, []).append(
                Finding("temporal_order", a.step.index, "out of order"))
        elif pos is not None:
            last = pos


def correct(j: Judgement) -> Correction:
    """Keep the right steps' wording; replace the wrong ones from the GT facts they own."""
    truth = j.truth
    bad: dict[int, list[Finding]] = {}
    for f in j.findings:
        if f.step is not None:
            bad.setdefault(f.step, []).append(f)
    inserts = sorted({f.insert_gt.index: f.insert_gt for f in j.findings
                      if f.insert_gt is not None}.values(), key=lambda g: g.start)
    _mark_out_of_order(j, bad)
    used: set[int] = set()
    out: list[str] = []
    notes: list[str] = []

    def emit_inserts(before: int | None) -> None:
        while inserts and (before is None or inserts[0].index < before):
            g = inserts.pop(0)
            if g.index not in used:
                used.add(g.index)
                out.append(render_gt_step(g, truth))
                notes.append(f"inserted the missing {g.name} (ground-truth step {g.index + 1})")

    for a in j.aligned:
        d = a.step
        if a.primary is not None:
            emit_inserts(a.primary.index)  # missing GT steps that come before this one
        if d.index not in bad:
            out.append(d.text)
            used |= {g.index for g in a.owned if any(compatible(c, g) for c in d.classes)}
            continue
        why = "; ".join(f"{f.dimension}: {f.message}" for f in bad[d.index])
        own = [g for g in (a.owned or ([a.primary] if a.primary else [])) if g.index not in used]
        if not own:
            notes.append(f"dropped Step{d.index + 1} ({why})")
            continue
        used |= {g.index for g in own}
        out.append(" ".join(render_gt_step(g, truth) for g in own))
        notes.append(f"rewrote Step{d.index + 1} from ground-truth step(s) "
                     f"{', '.join(str(g.index + 1) for g in own)} ({why})")
    emit_inserts(None)
    return Correction(out, notes)

