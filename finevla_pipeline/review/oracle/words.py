"""The factor words of a step's text, each with its role (see :mod:`.text`)."""

from __future__ import annotations

import re
from dataclasses import dataclass, field

from finevla_pipeline.review.oracle.common import COLOURS, NOUNS
from finevla_policy.vocab import DIRECTIONS

__all__ = ["VALID_AXES", "TextFacts", "text_facts"]

_D = "|".join(DIRECTIONS)
_COL = "|".join(COLOURS)
_NOUN = "|".join(NOUNS)
_OBJ = rf"(?:(?P<col>{_COL})\s+)?(?P<noun>{_NOUN})s?\b"
VALID_AXES = {"vertical", "forward", "left-right", "lateral", "horizontal", "closing",
              "forward-backward", "up-down"}

# (role, pattern); matched in this order, each match blanked before the next pattern
_ROLES: tuple[tuple[str, str], ...] = (
    ("axis", r"\babout (?:the|its) (?P<w>[a-z]+(?:-[a-z]+)?)(?: [a-z]+)? axis\b"),
    ("approach_move", rf"\bcoming in moving (?P<w>{_D})\b"),
    ("approach_side", (r"\bfrom (?:its |the )?(?P<w>left|right|front|back)(?: side)?\b"
                      r"|\bfrom (?P<w2>above|below|behind)\b")),
    ("arm", r"\b(?P<w>left|right) (?:arm|hand|gripper)s?\b"),
    ("zone", rf"\b(?P<w>left|right|{_COL}) zones?\b"),
    ("tip", rf"\b(?P<w>{_COL}) tip(?: (?:pointing )?(?P<w2>up|down)\b(?! about \d))?"),
    ("spatial", rf"\bto (?:the|its) (?P<w>left|right) of the {_OBJ}"),
    ("particle", r"\bpick(?:s|ed|ing)? (?:it |them )?(?P<w>up)\b"),
)
_REF = re.compile(rf"\b(?:on(?: top of)?|onto|next to|beside|near|above|over|behind|"
                  rf"in front of)\s+the\s+{_OBJ}")
_ANY_OBJ = re.compile(rf"\b{_OBJ}")
_IMPLIED = ((re.compile(r"\b(lift\w*|rais\w*|pick\w*)"), "up"), (re.compile(r"\blower\w*"), "down"))


@dataclass
class TextFacts:
    """The factor words of one step's text, by role."""

    motion: list[str] = field(default_factory=list)
    roles: dict[str, list[tuple[str, str | None]]] = field(default_factory=dict)
    rotations: list[str] = field(default_factory=list)
    objects: list[tuple[str | None, str]] = field(default_factory=list)  # outside references
    references: list[tuple[str | None, str]] = field(default_factory=list)
    extent_m: float = 0.0
    implied: list[str] = field(default_factory=list)  # directions the verbs imply

    def role(self, name: str) -> list[tuple[str, str | None]]:
        return self.roles.get(name, [])


def _blank(t: str, m: re.Match) -> str:
    return t[:m.start()] + " " * (m.end() - m.start()) + t[m.end():]


def text_facts(text: str) -> TextFacts:
    t = re.sub(r"\b(up|down)wards?\b", r"\1", text.lower())
    t = re.sub(r"counter[- ]?clockwise|anti[- ]?clockwise", "counterclockwise", t)
    t = re.sub(r"\b(gripper|hand|fingers) (?:on|around) the\b", r"\1 grips the", t)
    tf = TextFacts(rotations=re.findall(r"\b(?:counterclockwise|clockwise)\b", t))
    cm = re.search(r"about (\d+(?:\.\d+)?) cm", t)
    tf.extent_m = float(cm.group(1)) / 100 if cm else 0.0
    tf.implied = [w for pat, w in _IMPLIED if pat.search(t)]
    for role, pat in _ROLES:
        for m in list(re.finditer(pat, t)):
            gd = m.groupdict()
            w = gd.get("w") or gd.get("w2") or ""
            extra = gd.get("w2") if gd.get("w") else None
            if role == "spatial":
                extra = " ".join(x for x in (gd.get("col"), gd.get("noun")) if x)
            tf.roles.setdefault(role, []).append((w, extra))
            t = _blank(t, m)
    for m in list(_REF.finditer(t)):
        tf.references.append((m.group("col"), m.group("noun")))
        t = _blank(t, m)
    tf.objects = [(m.group("col"), m.group("noun")) for m in _ANY_OBJ.finditer(t)]
    tf.motion = re.findall(rf"\b({_D})\b", t)
    return tf


