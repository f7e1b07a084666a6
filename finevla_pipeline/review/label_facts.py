"""The factors an instruction can name, read three ways so they can be compared:

* :func:`signal_facts`: from an episode's own signals (the signal annotator's steps and the
  acting arm's end-effector track), what propagation gates on;
* :func:`text_facts_of_label`: from a label's words (a verified or propagated label);
* :func:`truth_facts`: from the sim ground truth (what the variant really did).

The factors: target object (colour + noun), acting arm, final-approach direction, rotation
direction of the held object about the vertical, tilt of the held object (the final pose of
the Pose task), the object it is stacked on, the zone it goes into (its side), retry.
A factor a side cannot observe is None.
"""

from __future__ import annotations

import json
import re
from dataclasses import asdict, dataclass
from typing import Any

from finevla_pipeline.annotate.kinematic import EpisodeSignals, KStep
from finevla_pipeline.review.oracle.draft import text_classes
from finevla_pipeline.review.oracle.words import text_facts
from finevla_policy.sim.recording import EpisodeTruth
from finevla_policy.vocab import APPROACH_MOVE

FACTORS = ("target", "arm", "approach", "rotation", "tilt", "base", "zone", "retry")
MIN_HELD_YAW_DEG = 30.0  # a held rotation about the vertical smaller than this is no turn
MIN_TILT_DEG = 45.0  # a held rotation about a horizontal axis larger than this is a tilt
MIN_ZONE_SHIFT_M = 0.05  # the lateral carry that says which side's zone it goes into
_APPROACH_LABEL = {"top": "down", "left": "right", "right": "left"}


@dataclass(frozen=True)
class Facts:
    target: str | None = None  # "red cube", "cube", "bar"
    arm: str | None = None  # "main" | "left" | "right" | "left+right"
    approach: str | None = None  # the final-approach motion: "down", "right", ...
    rotation: str | None = None  # "clockwise" | "counterclockwise" | "none"
    tilt: bool | None = None
    base: str | None = None  # "blue cube": what the target ends on top of
    zone: str | None = None  # "left" | "right" | "green"
    retry: bool | None = None

    def as_dict(self) -> dict[str, Any]:
        return {k: v for k, v in asdict(self).items() if v is not None}


def same_object(a: str, b: str) -> bool:
    """'red cube' vs 'cube': the nouns must agree, the colours where both name one."""
    wa, wb = a.split(), b.split()
    if wa[-1:] != wb[-1:]:
        return False
    ca, cb = set(wa[:-1]), set(wb[:-1])
    return not ca or not cb or bool(ca & cb)


def disagreements(a: Facts, b: Facts, factors: tuple[str, ...] = FACTORS,
                  unknown_ok: bool = False) -> list[str]:
    """The factors on which ``a`` and ``b`` differ. A factor known on one side only is a
    difference unless ``unknown_ok``; unknown on both sides is not."""
    out = []
    for f in factors:
        x, y = getattr(a, f), getattr(b, f)
        if x is None and y is None:
            continue
        if x is None or y is None:
            if not unknown_ok:
                out.append(f"{f}: {x} vs {y}")
            continue
        if f in ("target", "base") and same_object(str(x), str(y)):
            continue
        if x != y:
            out.append(f"{f}: {x} vs {y}")
    return out


# --------------------------------------------------------------------------- signals


def _held_span(ks: list[KStep]) -> tuple[KStep | None, list[KStep], KStep | None]:
    """The last grasp, the steps while it holds, and the release that ends it."""
    gi = max((i for i, k in enumerate(ks) if k.primitive == "grasp"), default=None)
    if gi is None:
        return None, [], None
    ri = next((i for i in range(gi + 1, len(ks)) if ks[i].primitive == "release"), len(ks))
    return ks[gi], ks[gi + 1:ri], ks[ri] if ri < len(ks) else None


def _held_rotation(held: list[KStep]) -> tuple[str, bool]:
    yaw = sum((k.rotation_deg or 0.0) * (1 if k.rotation_direction == "counterclockwise"
                                          else -1)
              for k in held if k.rotation_axis == "vertical" and k.rotation_direction)
    # one tilt the annotator split over consecutive steps (39 deg + 21 deg) is one tilt:
    # sum the degrees per axis before the threshold
    per_axis: dict[str, float] = {}
    for k in held:
        if k.rotation_axis in ("forward", "lateral"):
            per_axis[k.rotation_axis] = per_axis.get(k.rotation_axis, 0.0) + (k.rotation_deg or 0.0)
    tilt = any(deg >= MIN_TILT_DEG for deg in per_axis.values())
    rot = "none" if abs(yaw) < MIN_HELD_YAW_DEG else (
        "counterclockwise" if yaw > 0 else "clockwise")
    return rot, tilt


def _lateral(sig: EpisodeSignals, arm: str, grasp: KStep, release: KStep | None) -> str | None:
    a = sig.arms.get(arm)
    if a is None or a.eef is None or release is None:
        return None
    dy = float(a.eef[release.start, 1] - a.eef[min(grasp.stop, len(a.eef) - 1), 1])
    return None if abs(dy) < MIN_ZONE_SHIFT_M else ("left" if dy > 0 else "right")


def signal_facts(sig: EpisodeSignals, ks: list[KStep]) -> Facts:
    """What the episode's own signals say about each factor."""
    grasp, held, release = _held_span(ks)
    retry = any(k.retry or k.failure for k in ks) or \
        sum(k.primitive == "grasp" for k in ks) > 1
    if grasp is None:
        return Facts(retry=retry)
    before = [k for k in ks if k.stop <= grasp.start + 1 and k.primitive == "approach"]
    rot, tilt = _held_rotation(held)
    arm = "+".join(grasp.actors)
    return Facts(target=_norm_obj(grasp.target), arm=arm,
                 approach=before[-1].approach if before and before[-1].approach else None,
                 rotation=rot, tilt=tilt,
                 zone=_lateral(sig, grasp.actors[0], grasp, release), retry=retry)


def _norm_obj(name: Any) -> str | None:
    if not name:
        return None
    return str(name).replace("_", " ").strip().lower() or None


# --------------------------------------------------------------------------- label text


def _label_object(texts: list[str]) -> str | None:
    for t in texts:
        if set(text_classes(t)) & {"grasp", "lift", "carry", "place", "rotate"}:
            objs = [o for o in text_facts(t).objects if o[1] != "zone"]
            if objs:
                col, noun = objs[0]
                return f"{col} {noun}" if col else noun
    return None


def _held_texts(texts: list[str]) -> list[str]:
    """The steps between the first grasp and the release that follows it."""
    out, holding = [], False
    for t in texts:
        cls = set(text_classes(t))
        if "release" in cls and holding:
            break
        if holding:
            out.append(t)
        holding = holding or "grasp" in cls
    return out


def _held_turn(texts: list[str]) -> tuple[str | None, bool | None]:
    rots: set[str] = set()
    tilt = None
    for t in _held_texts(texts):
        low = t.lower()
        deg = re.search(r"(\d+(?:\.\d+)?)\s*degrees", low)
        if re.search(r"about the (forward|left-right|lateral|horizontal)", low):
            if deg and float(deg.group(1)) >= MIN_TILT_DEG:
                tilt = True
            continue
        if deg is None or float(deg.group(1)) >= MIN_HELD_YAW_DEG:
            rots |= set(text_facts(t).rotations)
    return (rots.pop() if len(rots) == 1 else None), tilt


def text_facts_of_label(steps: dict[str, str] | list[str]) -> Facts:
    """The factors a label's words name (None where the words say nothing)."""
    texts = list(steps.values()) if isinstance(steps, dict) else list(steps)
    low = " ".join(texts).lower()
    words = [text_facts(t) for t in texts]
    arms = sorted({w for tf in words for w, _ in tf.role("arm")})
    zones = [w for tf in words for w, _ in tf.role("zone")]
    base = re.search(r"\bon(?: top of)? the ((?:red|blue|green|yellow) )?(cube|block)\b",
                     re.sub(r"\b(gripper|hand|fingers) (?:on|around) the\b", "", low))
    approach = [w for tf in words for w, _ in tf.role("approach_move")] + [
        {"left": "right", "right": "left", "above": "down"}.get(w, w)
        for tf in words for w, _ in tf.role("approach_side")]
    rot, tilt = _held_turn(texts)
    if re.search(r"\bupright\b|stand\w* (?:it )?up", low):
        tilt = True
    elif re.search(r"\blay\w* (?:it )?(?:down )?flat|\blying\b", low):
        tilt = False
    retry = bool(re.search(r"did not hold|missed|attempt [2-9]|try again", low))
    return Facts(target=_label_object(texts), arm="+".join(arms) if arms else None,
                 approach=approach[0] if approach else None, rotation=rot, tilt=tilt,
                 base=(base.group(1) or "") + base.group(2) if base else None,
                 zone=zones[-1] if zones else None, retry=retry)


# --------------------------------------------------------------------------- ground truth


def truth_facts(rec: EpisodeTruth) -> Facts:
    """What the episode really did, from the sim ground truth."""
    lab = rec.labels
    rel = next((str((s.facts.get("final_configuration") or {}).get("relation", ""))
                for s in reversed(rec.steps) if s.facts), "")
    base = re.search(r"on top of the (\w+ \w+)", rel)
    zone = re.search(r"inside the (\w+) zone", rel)
    ang = lab.get("rotation_angle_deg")
    target = rec.target or (rec.steps and (rec.steps[0].facts.get("target_object") or {})
                            .get("category"))
    arm = lab.get("active_arm") or (rec.steps[0].arm if rec.steps else None)
    attempts = int(lab.get("grasp_attempts", 1) or 1)
    return Facts(target=_norm_obj(target), arm=arm,
                 approach=_APPROACH_LABEL.get(str(lab.get("approach_direction")), None)
                 if "approach_direction" in lab else _gt_approach(rec),
                 rotation=_gt_rotation(rec) if ang is None else
                 ("counterclockwise" if float(ang) > 0 else "clockwise"),
                 tilt=None if "final_pose" not in lab else lab["final_pose"] == "upright",
                 base=base.group(1) if base else None,
                 zone=zone.group(1) if zone else None,
                 retry=bool(rec.retry) if rec.retry is not None else attempts > 1)


def _gt_rotation(rec: EpisodeTruth) -> str | None:
    """The held turn of the GT's rotate steps (labels without a rotation angle)."""
    yaw = sum(float((s.facts.get("trajectory_orientation") or {}).get("rotation_angle_deg")
                    or 0.0) for s in rec.steps if s.name == "rotate")
    if not any(s.name == "rotate" for s in rec.steps):
        return None
    return "none" if abs(yaw) < MIN_HELD_YAW_DEG else (
        "counterclockwise" if yaw > 0 else "clockwise")


def _gt_approach(rec: EpisodeTruth) -> str | None:
    for s in rec.steps:
        a = (s.facts.get("contact_approach") or {}).get("approach_direction")
        if a in APPROACH_MOVE:
            return APPROACH_MOVE[a]
    return None


def label_contradicts_truth(label: Facts, truth: Facts) -> list[str]:
    """The factors the label names that the ground truth contradicts (unnamed ones pass)."""
    named = tuple(f for f in FACTORS if getattr(label, f) is not None
                  and getattr(truth, f) is not None)
    return disagreements(label, truth, named)


def label_accuracy(rows: list[dict[str, Any]], truths: dict[int, EpisodeTruth]
                   ) -> tuple[dict[str, dict[str, Any]], list[str]]:
    """Per provenance: labels with ground truth, how many name only GT-true factors, the
    share; and the contradictions of propagated labels ("episode: factor: label vs GT")."""
    acc: dict[str, dict[str, Any]] = {}
    bad_propagated: list[str] = []
    for r in rows:
        rec = truths.get(int(r["episode_index"]))
        if rec is None:
            continue
        steps = json.loads(r["steps_json"] or "{}")
        diff = label_contradicts_truth(text_facts_of_label(steps), truth_facts(rec))
        a = acc.setdefault(str(r["provenance"]), {"labels": 0, "matching": 0})
        a["labels"] += 1
        a["matching"] += not diff
        if diff and r["provenance"] == "propagated":
            bad_propagated.append(f"{r['episode_id']}: {'; '.join(diff)}")
    for a in acc.values():
        a["share"] = round(a["matching"] / a["labels"], 4) if a["labels"] else None
    return acc, bad_propagated


# --------------------------------------------------------------------------- one source's outcome


def propagation_outcome(verified: list[dict[str, Any]], clusters: list[dict[str, Any]],
                        truths: dict[int, EpisodeTruth], oracle: str = "sim-oracle"
                        ) -> dict[str, Any]:
    """What propagation and the sim oracle did on one source, against its ground truth:
    propagated labels, those naming a factor the member's GT contradicts, those given to a
    member of another variant or retry than its representative (named or not), coverage
    (propagated / cluster members) and representatives approved as written by ``oracle``."""
    reps = {str(c["episode_id"]) for c in clusters if c["is_representative"]}
    members = len(clusters) - len(reps)
    prop = [r for r in verified if r["provenance"] == "propagated"]
    _, bad = label_accuracy(prop, truths)
    by_id = {t.episode_id: t for t in truths.values()}

    def key(eid: Any) -> tuple | None:
        t = by_id.get(str(eid))
        return None if t is None else (t.variant, bool(t.retry))

    other = [r["episode_id"] for r in prop
             if key(r["episode_id"]) != key(r["representative_episode_id"])]
    own = [r for r in verified if r["provenance"] == "verified" and r["reviewer"] == oracle]
    rep_rows = [r for r in own if str(r["episode_id"]) in reps]
    mem_rows = [r for r in own if str(r["episode_id"]) not in reps]
    return {"episodes": len(truths), "clusters": len({c["cluster"] for c in clusters}),
            "representatives": len(reps), "members": members,
            "propagated": len(prop), "contradicting": len(bad),
            "other_variant_or_retry": len(other),
            "coverage": round(len(prop) / members, 3) if members else None,
            "reps_reviewed": len(rep_rows),
            "reps_approved_as_written": sum(r["decision"] == "approved" for r in rep_rows),
            "members_reviewed": len(mem_rows),
            "members_approved_as_written": sum(r["decision"] == "approved" for r in mem_rows),
            "examples": bad[:5] + [f"{e}: other variant/retry" for e in other[:5]]}
