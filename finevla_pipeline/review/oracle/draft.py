"""Draft steps as the oracle reads them: text, structured slots and a frame span."""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Any

from finevla_pipeline.review.oracle.common import COLOURS, NOUNS
from finevla_pipeline.review.oracle.words import TextFacts, text_facts
from finevla_pipeline.review.textdiff import normalize_steps
from finevla_policy.vocab import norm_rotation

__all__ = ["DStep", "draft_steps", "text_classes"]

_REACH = (r"\b(reach\w*|approach\w*|toward|retreat\w*|"
          r"mov\w* (?:the gripper|above|over|up|down|away))")
_TEXT_PRIMS = (("release", (r"\b(releas\w*|let(?:s)? go|open(?:s|ed|ing)? (?:its|the) "
                            r"(?:gripper|hand|fingers))")),
               ("grasp", (r"\b(grasp\w*|grab\w*|pick(?:s|ed)? up|pick\w*|clos\w* (?:its|the) "
                          r"(?:gripper|hand|fingers))")),
               ("lift", r"\b(lift\w*|rais\w*)"), ("rotate", r"\b(turn\w*|rotat\w*)"),
               ("place", r"\b(put\w*|plac\w*|stack\w*|set\w* (?:it )?down|lower\w*)"),
               ("push", r"\bpush\w*"), ("carry", r"\b(carr\w*|transport\w*|bring\w*)"),
               ("reach", _REACH))
_FAIL_TEXT = re.compile(r"did not hold|missed|fail\w*|slipp\w*|again")


def text_classes(text: str) -> list[str]:
    t = text.lower()
    hits = []
    for name, pat in _TEXT_PRIMS:
        m = re.search(pat, t)
        if m:
            hits.append((m.start(), name))
    if any(n == "release" for _, n in hits) and re.search(r"did not hold|missed", t):
        hits = [h for h in hits if h[1] != "grasp"]  # "the grasp did not hold"
    if len(hits) > 1 and re.search(r", (?:while )?rotating\b", t) and \
            not re.search(r"\b(?:turn\w*|rotates)\b", t):
        hits = [h for h in hits if h[1] != "rotate"]  # "moves ..., rotating ...": a manner
    return [n for _, n in sorted(hits)] or ["other"]


def _slot_class(prim: str, gripper: str | None) -> str:
    if prim in ("approach", "retreat"):
        return "reach"
    if prim == "move":
        return "carry" if gripper in ("closed", "closing") else "reach"
    return prim


@dataclass
class DStep:
    index: int
    text: str
    slots: dict[str, Any]
    span: tuple[int, int] | None  # frames [start, end)
    _words: TextFacts | None = None

    @property
    def words(self) -> TextFacts:
        """The factor words of the text, each with its role (parsed once)."""
        if self._words is None:
            self._words = text_facts(self.text)
        return self._words

    def s(self, dim: str, slot: str) -> Any:
        return (self.slots.get(dim) or {}).get(slot)

    @property
    def classes(self) -> list[str]:
        prim = self.s("action_sequence", "primitive")
        if prim:
            return [_slot_class(str(prim), self.s("action_sequence", "gripper_state"))]
        return text_classes(self.text)

    @property
    def dirs(self) -> tuple[str, ...]:
        d = self.s("trajectory_orientation", "translation_direction")
        return tuple(d) if isinstance(d, list) else ()

    @property
    def extent(self) -> float:
        return float(self.s("trajectory_orientation", "extent_m") or 0.0)

    def rotation(self) -> tuple[str | None, str | None, float | None]:
        """(direction, axis, degrees) the step claims, from slots or the text."""
        d = self.s("trajectory_orientation", "rotation_direction")
        if d:
            ang = self.s("trajectory_orientation", "rotation_angle_deg")
            return (norm_rotation(d), self.s("trajectory_orientation", "rotation_axis") or
                    "vertical", None if ang is None else float(ang))
        t = self.text.lower()
        m = re.search(r"(counter[- ]?clockwise|anti[- ]?clockwise|clockwise)", t)
        if not m:
            return None, None, None
        axis = "vertical"
        if re.search(r"about the (left-right|lateral|forward|horizontal)", t):
            axis = "lateral" if re.search(r"left-right|lateral", t) else "forward"
        deg = re.search(r"(\d+(?:\.\d+)?)\s*degrees", t)
        return norm_rotation(m.group(1)), axis, float(deg.group(1)) if deg else None

    def arms(self) -> set[str]:
        a = self.s("active_actor", "actor")
        if a:
            return {"left"} if a.startswith("left") else {"right"} if a.startswith("right") \
                else {"left", "right"} if a.startswith("both") else set()
        t = self.text.lower()
        if re.search(r"\bboth (?:arms|hands|grippers)", t):
            return {"left", "right"}
        return set(re.findall(r"\b(left|right) (?:arm|hand|gripper)", t))

    def failure(self) -> bool | None:
        fr = self.slots.get("failure_recovery") or {}
        if fr.get("failure_type"):
            return True
        if "release" in self.classes and _FAIL_TEXT.search(self.text.lower()) and \
                re.search(r"did not hold|missed|fail", self.text.lower()):
            return True
        return None

    def attempt(self) -> int | None:
        fr = self.slots.get("failure_recovery") or {}
        if fr.get("attempt"):
            return int(fr["attempt"])
        m = re.search(r"attempt (\d+)", self.text.lower())
        return int(m.group(1)) if m else None

    def phrases(self) -> list[tuple[str | None, str]]:
        """(colour or None, noun) for every object phrase, in textual order (slots first)."""
        out: list[tuple[str | None, str]] = []
        tobj = self.slots.get("target_object") or {}
        if tobj.get("category") or tobj.get("colour"):
            cat = str(tobj.get("category") or "")
            col = str(tobj.get("colour") or "") or None
            words = cat.lower().split()
            noun = next((w for w in reversed(words) if w in NOUNS), None)
            colw = col or next((w for w in words if w in COLOURS), None)
            if noun:
                out.append((colw, noun))
        for m in re.finditer(r"\b(?:(" + "|".join(COLOURS) + r")\s+)?(" + "|".join(NOUNS) +
                             r")s?\b", self.text.lower()):
            ph = (m.group(1), m.group(2))
            if ph not in out:
                out.append(ph)
        return out


def draft_steps(steps: dict[str, str], slots: dict[str, Any] | None, fps: float
                ) -> list[DStep]:
    norm = normalize_steps(steps)
    raw_keys = sorted(steps, key=lambda k: int(k[4:]) if k[4:].isdigit() else 10**9)
    slots = slots or {}
    out = []
    for i, (key, text) in enumerate(norm.items()):
        sl = slots.get(raw_keys[i]) if i < len(raw_keys) else None
        sl = dict(sl) if isinstance(sl, dict) else {}
        span = sl.pop("_span_s", None)
        fr = None
        if isinstance(span, (list, tuple)) and len(span) == 2 and span[0] is not None:
            a = math.floor(float(span[0]) * fps + 1e-6)
            b = round(float(span[1] if span[1] is not None else span[0]) * fps) + 1
            fr = (a, max(b, a + 1))
        out.append(DStep(i, text, sl, fr))
    return out

