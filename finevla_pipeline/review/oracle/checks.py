"""One check per verification dimension (SPEC §7), each judging one aligned draft step (or
the whole draft) against the ground-truth facts and recording findings.

The per-step checks read the facts a step states from its slots and its text
(:mod:`.text` adds the checks of the text's own factor words and of text against slots).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from finevla_pipeline.review.oracle.alignment import Aligned, compatible
from finevla_pipeline.review.oracle.common import (
    APPROACH_MOVE,
    CONTACT_WORDS,
    KEY_CLASSES,
    NOUN_ALIASES,
    OPPOSITE,
    Tolerances,
)
from finevla_pipeline.review.oracle.draft import DStep
from finevla_pipeline.review.oracle.findings import Findings
from finevla_pipeline.review.oracle.truth import GTStep, Truth

__all__ = ["StepCtx", "check_actor", "check_contact", "check_hallucinated", "check_objects",
           "check_omissions", "check_order", "check_rotation", "check_state",
           "check_translation"]


@dataclass
class StepCtx:
    """One aligned draft step with everything a check needs."""

    a: Aligned
    truth: Truth
    tol: Tolerances
    out: Findings

    @property
    def d(self) -> DStep:
        return self.a.step

    @property
    def k(self) -> int:
        return self.a.step.index

    @property
    def name(self) -> str:
        return f"Step{self.k + 1}"

    @property
    def ctx(self) -> list[GTStep]:
        """The GT steps the step may be judged against (near, else its primary match)."""
        return self.a.near or ([self.a.primary] if self.a.primary else [])

    @property
    def own(self) -> list[GTStep]:
        """The GT steps the step describes (owned, else its primary match)."""
        return self.a.owned or ([self.a.primary] if self.a.primary else [])

    def fail(self, dim: str, msg: str) -> None:
        sep = "" if msg.startswith(":") else " "
        self.out.fail(dim, self.k, f"{self.name}{sep}{msg}")


# --------------------------------------------------------------------------- hallucinations


def check_hallucinated(c: StepCtx) -> bool:
    """A step after the episode, or a primitive matching none of the GT steps at its time.
    Returns False when the step lies outside the episode (no other check applies)."""
    d, near = c.d, c.a.near
    if d.span is not None and d.span[0] >= c.truth.steps[-1].end:
        c.fail("hallucinated_events", "is after the episode's last step")
        return False
    if c.a.primary is None or not all(any(compatible(x, g) for g in near) for x in d.classes
                                      if x != "other"):
        gt_names = "/".join(g.name for g in c.a.group) or "nothing"
        c.fail("hallucinated_events", f"describes {'+'.join(d.classes)}; the ground truth at "
               f"that time is {gt_names}")
    else:
        c.out.ok("hallucinated_events")
    return True


# --------------------------------------------------------------------------- actor


def check_actor(c: StepCtx) -> None:
    arms = c.d.arms()
    if not arms or not c.ctx:
        return
    gt_arms = {g.arm for g in c.ctx}
    if arms <= gt_arms:
        c.out.ok("actor_identity")
        return
    who = "the arm (single-arm robot)" if gt_arms == {"main"} else \
        " and ".join(sorted(gt_arms)) + " arm"
    c.fail("actor_identity", f"names the {' and '.join(sorted(arms))} arm; it is {who}")


# --------------------------------------------------------------------------- objects


def thing_ok(ph: tuple[str | None, str], things: list[tuple[set[str], str]]) -> bool:
    col, noun = ph
    for cols, n in things:
        nouns = NOUN_ALIASES.get(n, {n})
        if noun in nouns and (col is None or col in cols or
                              (col in ("wood", "wooden") and n == "bar")):
            return True
    return False


def is_target(ph: tuple[str | None, str], truth: Truth) -> bool:
    t = truth.target
    cols = set(re.findall(r"[a-z]+", str(t.get("colour", "")).lower()))
    nouns = NOUN_ALIASES.get(str(t.get("category", "")), {str(t.get("category", ""))})
    return ph[1] in nouns and (ph[0] is None or ph[0] in cols or
                               (ph[0] == "wooden" and "wood" in cols))


_MANIPULATES = {"grasp", "lift", "carry", "place", "rotate", "hold"}


def check_objects(c: StepCtx) -> None:
    things = c.truth.things()
    refs = set(c.d.words.references) - set(c.d.words.objects)
    for j, ph in enumerate(p for p in c.d.phrases() if p not in refs):
        label = " ".join(x for x in ph if x)
        if not thing_ok(ph, things):
            c.fail("object_identity", f"names a {label}, which is not in the scene (target: "
                   f"{c.truth.target_phrase()})")
        elif j == 0 and ph[1] != "zone" and not is_target(ph, c.truth) and \
                set(c.d.classes) & _MANIPULATES:
            c.fail("object_identity", f"manipulates the {label}; the target is the "
                   f"{c.truth.target_phrase()}")
        else:
            c.out.ok("object_identity")


# --------------------------------------------------------------------------- contact


def _gt_regions(truth: Truth) -> list[str]:
    regions = [str(g.f("contact_approach", "contact_region", "")) for g in truth.steps]
    return [r for r in regions if r and r != "none"]


def check_contact(c: StepCtx) -> None:
    """The final-approach direction and any named contact part."""
    d = c.d
    ad = d.s("contact_approach", "approach_direction")
    if ad and c.ctx:
        gts_app = {APPROACH_MOVE.get(str(g.f("contact_approach", "approach_direction")))
                   for g in c.ctx} - {None}
        if gts_app and ad in gts_app:
            c.out.ok("contact_region")
        elif gts_app:
            c.fail("contact_region", f"comes in moving {ad}; the ground truth approach is "
                   f"{'/'.join(sorted(gts_app))}")
    regions = _gt_regions(c.truth)
    cr = d.s("contact_approach", "contact_region")
    low = re.sub(r"\bwith an? \w+ tip\b", "", d.text.lower())  # the bar's name, no contact
    words = set(re.findall(r"[a-z]+", str(cr).lower())) if cr else (
        set(re.findall(r"[a-z]+", low)) & set(CONTACT_WORDS)
        if "grasp" in d.classes and not re.search(r"on top of|top of the", low) else set())
    words &= set(CONTACT_WORDS)
    if not words or not regions:
        return
    gtw = set(re.findall(r"[a-z]+", " ".join(regions).lower()))
    gtw |= {"side"} if "sides" in gtw else set()
    gtw |= {"centre", "center"} if "middle" in gtw else set()
    if words <= gtw | {"sides"}:
        c.out.ok("contact_region")
    else:
        c.fail("contact_region", f"grasps the {'/'.join(sorted(words))}; the ground truth "
               f"contact is {regions[0]}")


# --------------------------------------------------------------------------- motion


def bad_directions(dirs: tuple[str, ...], extent: float, c: StepCtx) -> list[str]:
    """The claimed directions the GT contradicts: a direction whose opposite the GT steps
    the draft step describes have (on any axis, dominant or minor), or a dominant first
    direction that no GT step near it has."""
    allowed = set().union(*(g.dirs for g in c.ctx))
    own = set().union(*(g.dirs for g in c.own)) if c.own else set()
    p = c.a.primary
    bad = []
    for j, w in enumerate(dirs):
        if OPPOSITE[w] in own and w not in own:
            bad.append(f"{w} (ground truth: {OPPOSITE[w]})")
        elif w not in allowed and j == 0 and extent >= c.tol.dominant_extent_m:
            gt = " and ".join(p.dirs) if p and p.dirs else "no motion along that axis"
            bad.append(f"{w} (ground truth: {gt})")
    return bad


def check_translation(c: StepCtx) -> None:
    if not c.d.dirs or not c.ctx:
        return
    bad = bad_directions(c.d.dirs, c.d.extent, c)
    if bad:
        c.fail("motion_direction", f"moves {', '.join(bad)}")
    else:
        c.out.ok("motion_direction")


def recorded_track(c: StepCtx):
    """The recorded TCP poses (T, 7) over the step's span (the GT arm's), when the GT has
    them, else None."""
    tcp, p, span = c.truth.tcp, c.a.primary, c.d.span
    if not tcp or p is None or span is None:
        return None
    arm = p.arm if p.arm in tcp else next(iter(tcp)) if len(tcp) == 1 else None
    if arm is None:
        return None
    a, b = max(0, span[0]), min(len(tcp[arm]), span[1])
    return tcp[arm][a:b] if b - a >= 2 else None


def recorded_yaw(c: StepCtx) -> float | None:
    """The recorded turn about the vertical over the step's span (degrees, + = ccw)."""
    import numpy as np
    from scipy.spatial.transform import Rotation

    tr = recorded_track(c)
    if tr is None:
        return None
    rv = (Rotation.from_quat(tr[-1, 3:7]) * Rotation.from_quat(tr[0, 3:7]).inv()).as_rotvec()
    return float(np.degrees(rv[2]))


def gt_yaw(c: StepCtx) -> float:
    own = c.a.owned or c.a.group
    return sum(g.yaw for g in own) if own else 0.0


def check_rotation(c: StepCtx, claim: tuple[str | None, str | None, float | None] | None = None
                   ) -> None:
    """Vertical-axis rotation direction against the GT yaw over the step; ``claim``
    (direction, axis, degrees) defaults to what the step's slots (else text) say."""
    rdir, raxis, rdeg = claim if claim is not None else c.d.rotation()
    gt_rot_step = any(g.name in ("rotate", "tilt") for g in c.a.group)
    if not rdir or not c.ctx:
        return
    yaw, tol, classes = gt_yaw(c), c.tol, c.d.classes
    gdir = None if abs(yaw) < tol.gt_rotation_deg else (
        "counterclockwise" if yaw > 0 else "clockwise")
    if raxis != "vertical" or rdir == "other":
        if raxis != "vertical" and raxis:
            _check_horizontal_rotation(c, rdir, raxis, gt_rot_step)
        return
    if gdir == rdir:
        c.out.ok("motion_direction")
        return
    small = (rdeg or 0.0) < tol.align_rotation_deg and "reach" in classes
    if gdir is None:
        if not small and "rotate" in classes:
            if not gt_rot_step and "hallucinated_events" in c.out.clean_here(c.k):
                c.fail("hallucinated_events", ": a rotation that does not happen")
        elif not small and _recorded_turn_agrees(c, rdir):
            # the GT splits the steps elsewhere (e.g. the tail of the approach's turn inside
            # the draft's descent): the recorded TCP turns this way over the step's span
            c.out.ok("motion_direction")
        elif not small:
            c.fail("motion_direction", f"rotates {rdir} by about {round(rdeg or 0)} degrees; "
                   "the ground truth has no rotation there")
    else:  # the GT turns the other way by at least gt_rotation_deg: wrong, however small
        c.fail("motion_direction", f"rotates {rdir}; the ground truth rotates {gdir} by about "
               f"{round(abs(yaw))} degrees")


def _recorded_turn_agrees(c: StepCtx, rdir: str) -> bool:
    yaw = recorded_yaw(c)
    if yaw is None or abs(yaw) < c.tol.gt_rotation_deg:
        return False
    return rdir == ("counterclockwise" if yaw > 0 else "clockwise")


def _gt_axes(c: StepCtx) -> dict[str, str]:
    """Rotation axis -> direction ("clockwise" / "counterclockwise" / "none") that the GT
    records on the aligned steps (generator >= 4 records the tilt's measured axis; older
    ground truth records yaw only, i.e. "vertical")."""
    out: dict[str, str] = {}
    for g in c.a.group:
        axis = g.f("trajectory_orientation", "rotation_axis")
        if axis:
            d = str(g.f("trajectory_orientation", "rotation_direction") or "none")
            out[str(axis)] = d.replace("counter-clockwise", "counterclockwise")
    return out


def _check_horizontal_rotation(c: StepCtx, rdir: str | None, raxis: str,
                               gt_rot_step: bool) -> None:
    """A rotation about a horizontal axis (both sides use the dominant rotation-vector
    component, counterclockwise seen from the axis' positive end): right when the GT turns
    about the same axis the same way; wrong when the GT names another axis or direction."""
    axes = _gt_axes(c)
    if raxis in axes:
        gdir = axes[raxis]
        if rdir in (None, "other") or gdir == "none" or gdir == rdir:
            c.out.ok("motion_direction")
        else:
            c.fail("motion_direction", f"rotates {rdir} about the {raxis} axis; the ground "
                   f"truth rotates {gdir} about it")
    elif gt_rot_step:
        named = ", ".join(sorted(axes)) or "vertical"
        c.fail("motion_direction", f"rotates about the {raxis} axis; the ground truth "
               f"rotates about the {named}")


# --------------------------------------------------------------------------- state


def _check_gripper(c: StepCtx) -> None:
    gs = c.d.s("action_sequence", "gripper_state")
    if not gs or not c.ctx:
        return
    closed = gs in ("closed", "closing")
    gt_states = {g.gripper for g in c.ctx} - {None}
    if not gt_states or any((s in ("closed", "closing")) == closed for s in gt_states):
        c.out.ok("state_transition")
    else:
        c.fail("state_transition", f": gripper {gs}; the ground truth gripper is "
               f"{'/'.join(sorted(gt_states))}")


def _check_release(c: StepCtx) -> None:
    if "release" not in c.d.classes or c.a.primary is None:
        return
    claims_fail = bool(c.d.failure())
    gt_fail = any(g.failure and "release" in g.classes for g in c.a.near)
    gt_plain = any(g.name == "release" for g in c.a.near)
    if gt_fail and not claims_fail and not gt_plain:
        c.fail("state_transition", "lets go of the object; the ground truth is a missed grasp "
               "(the gripper reopens and backs off to retry)")
    elif claims_fail and not gt_fail:
        c.fail("hallucinated_events", "reports a failed grasp; the grasp held")
    elif gt_fail or gt_plain:
        c.out.ok("state_transition")


def _check_attempt(c: StepCtx) -> None:
    att = c.d.attempt()
    if att is None or "grasp" not in c.d.classes or not c.ctx:
        return
    gatt = max((g.attempt for g in c.ctx if "grasp" in g.classes), default=None)
    if gatt is not None and gatt != att:
        c.fail("state_transition", f"says attempt {att}; it is attempt {gatt}")


_END_RE = re.compile(r"\b(?:in|into|inside) the (left |right |green |blue |red )?zone"
                     r"|\bon (?:top of )?the (red|blue|yellow|green) (?:cube|block)")


def _check_end_location(c: StepCtx) -> None:
    truth, low = c.truth, c.d.text.lower()
    for m in _END_RE.finditer(low):
        claim = m.group(0)
        if re.search(r"(?:gripper|hand|fingers|clos\w*|grasp\w*)\s*$", low[:m.start()]):
            continue  # "closes its gripper on the red cube" is a grasp, not where it ends
        rels = {g.relation.lower() for g in truth.steps}
        side = (m.group(1) or m.group(2) or "").strip()
        target_rel = [r for r in rels if ("zone" in r) == ("zone" in claim)
                      and ("zone" in r or "on top" in r)]
        if not target_rel:
            continue
        if any(side in r for r in target_rel) or not side:
            c.out.ok("state_transition")
        else:
            c.fail("state_transition", f"ends '{claim}'; the ground truth is "
                   f"{truth.steps[-1].relation.lower()}")


def check_state(c: StepCtx) -> None:
    """Gripper state, failure vs success, attempt number, end location."""
    _check_gripper(c)
    _check_release(c)
    _check_attempt(c)
    _check_end_location(c)


# --------------------------------------------------------------------------- episode level


def _lcs(a: list[str], b: list[str]) -> int:
    t = [[0] * (len(b) + 1) for _ in range(len(a) + 1)]
    for i in range(1, len(a) + 1):
        for j in range(1, len(b) + 1):
            same = a[i - 1] == b[j - 1] or (a[i - 1] == "place" and b[j - 1] == "release")
            t[i][j] = t[i - 1][j - 1] + 1 if same else max(t[i - 1][j], t[i][j - 1])
    return t[-1][-1]


def _dedupe(xs: list[str]) -> list[str]:
    return [x for k, x in enumerate(xs) if k == 0 or xs[k - 1] != x]


def check_order(al: list[Aligned], truth: Truth, out: Findings) -> None:
    """Spans run forward, and the draft's key events embed in the GT's key-event order."""
    prev_start = -1
    for a in al:
        if a.step.span is not None:
            if a.step.span[0] < prev_start:
                out.fail("temporal_order", a.step.index,
                         f"Step{a.step.index + 1} starts before the previous step")
            prev_start = a.step.span[0]
    dk = _dedupe([c for a in al for c in a.step.classes if c in KEY_CLASSES])
    gk = _dedupe([c for g in truth.steps for c in g.classes if c in KEY_CLASSES])
    matchable = [c for c in dk if c in gk or c == "place" and "release" in gk]
    if _lcs(matchable, gk) < len(matchable):
        out.fail("temporal_order", None, f"the draft's events ({' > '.join(dk)}) are out of "
                 f"the ground truth's order ({' > '.join(gk)})")
    elif len(al) > 1:
        out.ok("temporal_order")


def _covered(al: list[Aligned], truth: Truth) -> set[int]:
    releases = {g.index for g in truth.steps if g.name == "release"}
    places = any("place" in a.step.classes for a in al)
    if all(a.step.span is None for a in al):
        # without spans only the order match says what is covered; text drafts often fold
        # the release into "place it in the zone"
        return {a.primary.index for a in al if a.primary is not None} | (
            releases if places else set())
    covered: set[int] = set()
    any_release = any("release" in a.step.classes for a in al)
    for a in al:
        covered |= {g.index for g in a.near if any(compatible(x, g) for x in a.step.classes)}
        if any(x in ("place", "release") for x in a.step.classes):
            covered |= {g.index for g in a.near if g.name == "retry"}
        if "place" in a.step.classes and not any_release:
            covered |= releases  # "place it in the zone" folds the release in
    return covered


def check_omissions(al: list[Aligned], truth: Truth, out: Findings) -> None:
    """GT grasp, release, retry and rotate steps no draft step describes."""
    covered = _covered(al, truth)
    for g in truth.steps:
        if g.index in covered:
            continue
        if g.name in ("rotate", "tilt"):
            out.fail("motion_direction", None, f"the {g.name} ({round(abs(g.yaw))} degrees) "
                     "is missing", insert_gt=g)
        elif g.name in ("grasp", "release", "retry"):
            what = "missed grasp and retry" if g.name == "retry" else g.name
            out.fail("state_transition", None, f"the {what} at frame {g.start} is missing",
                     insert_gt=g)
