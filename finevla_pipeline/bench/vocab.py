"""Closed vocabularies of RoboFine-Bench: the values a fact may take, their surface forms,
and which values contradict which.

Each :class:`Vocab` is one slot's closed set of values (``left arm``, ``right arm``, ...).
A value has *surface forms* (regexes over lower-cased text) used by the structured caption
judge and by the lenient answer extraction; two different values of one vocabulary
contradict each other unless the vocabulary lists them as compatible. Multiple-choice
distractors are drawn from these vocabularies (plus the scene's own objects).
"""

from __future__ import annotations

import functools
import re
from dataclasses import dataclass, field
from itertools import combinations

from finevla_policy.vocab import DIRECTION_ORDER
from finevla_policy.vocab import OPPOSITE as _OPPOSITE


@dataclass(frozen=True)
class Vocab:
    name: str
    forms: dict[str, tuple[str, ...]]  # value -> regexes (matched on word boundaries)
    compatible: frozenset[frozenset[str]] = field(default_factory=frozenset)

    @property
    def values(self) -> tuple[str, ...]:
        return tuple(self.forms)

    def contradicts(self, a: str, b: str) -> bool:
        return a != b and frozenset((a, b)) not in self.compatible

    def found(self, text: str) -> set[str]:
        """The values of this vocabulary that ``text`` mentions."""
        low = text.lower()
        return {v for v in self.forms if _pattern(self.name, v).search(low)}


@functools.cache
def _pattern(vocab: str, value: str) -> re.Pattern[str]:
    forms = VOCABS[vocab].forms[value]
    return re.compile(r"(?<![a-z-])(?:" + "|".join(forms) + r")(?![a-z])")


def _v(name: str, forms: dict[str, tuple[str, ...]], compatible: tuple[tuple[str, str], ...] = ()
       ) -> Vocab:
    return Vocab(name, forms, frozenset(frozenset(p) for p in compatible))


# primitives of the sim's scripted steps (facts.PRIMITIVES) and of real annotations
PRIMITIVE = _v("primitive", {
    "reach": ("reach(?:es|ing)?", "approach(?:es|ing)?", "goes to",
              "(?:moves?|goes|travels?) [a-z0-9 ,.]{0,40}?(?:to|toward|towards|over|above) the"),
    "descend": ("descend(?:s|ing)?", "moves? down", "lowers? the gripper", "goes down"),
    "grasp": ("grasp(?:s|ing)?", "grip(?:s|ping)?", "closes? (?:its |the )?(?:gripper|fingers)",
              "picks? up", "grabs?"),
    "retry": ("retr(?:y|ies|ying)", "tries again", "re-?attempts?", "backs? off",
              "opens? (?:its |the )?gripper again", "did not hold", "misses"),
    "lift": ("lift(?:s|ing)?", "raises?", "picks? up"),
    "carry": ("carr(?:y|ies|ying)", "transports?",
              ("moves? (?:it|the [a-z]+(?: [a-z]+)?) (?:[a-z]+ )?(?:backward|forward|left|right|"
              "up|down|to|toward|towards|over|across)")),
    "lower": ("lower(?:s|ing)?", "puts? (?:it )?down", "sets? (?:it )?down", "places?"),
    "release": ("releases?", "opens? (?:its |the )?(?:gripper|fingers)", "lets? go", "drops?"),
    "retreat": ("retreats?", "withdraws?", "moves? away", "backs? away",
                "moves? [a-z0-9 ]{0,30}?away from"),
    "rotate": ("rotat(?:e|es|ing)", "turns?", "twists?"),
    "tilt": ("tilt(?:s|ing)?", "tips?", "stands? (?:it|the \\w+) up"),
    "hold": ("hold(?:s|ing)?", "keeps? (?:it|the \\w+) (?:still|steady)"),
    "push": ("push(?:es|ing)?", "shoves?", "slides?"),
}, compatible=(("grasp", "lift"), ("descend", "lower"), ("lower", "release"), ("reach", "descend"),
               ("carry", "lower"), ("carry", "reach"), ("retreat", "retry"), ("release", "retry"),
               ("retry", "reach")))

ARM = _v("arm", {
    "left arm": ("left arm", "left gripper", "left hand", "left robot"),
    "right arm": ("right arm", "right gripper", "right hand", "right robot"),
    "both arms": ("both arms", "both grippers", "two arms", "both hands"),
})

END_EFFECTOR = _v("end_effector", {
    "parallel-jaw gripper": ("parallel[- ]jaw gripper", "two-finger gripper", "gripper"),
    "suction cup": ("suction cup", "suction gripper", "vacuum"),
    "dexterous hand": ("dexterous hand", "five-finger hand", "humanoid hand"),
    "hook": ("hook",),
})

DIRECTION = _v("direction", {
    "up": ("up", "upward(?:s)?", "raises?", "lifts?"),
    "down": ("down", "downward(?:s)?", "lowers?", "descends?"),
    "forward": ("forward(?:s)?", "away from the robot", "ahead"),
    "backward": ("backward(?:s)?", "toward the robot", "towards the robot", "back toward"),
    "left": ("left(?:ward)?", "to the left"),
    "right": ("right(?:ward)?", "to the right"),
}, compatible=tuple((a, b) for a, b in combinations(DIRECTION_ORDER, 2) if _OPPOSITE[a] != b))
# the direction words (finevla_policy.vocab) in the bench's order, each to its opposite
OPPOSITE = {d: _OPPOSITE[d] for d in DIRECTION_ORDER}

ROTATION = _v("rotation", {
    "clockwise": ("clockwise",),
    "counter-clockwise": ("counter-?clockwise", "anti-?clockwise", "counterclockwise"),
    "no rotation": ("no rotation", "without rotating", "does not rotate", "doesn't rotate"),
})

APPROACH = _v("approach", {
    "from above": ("from above", "from the top", "top-down", "from overhead", "vertically",
                   "(?:comes?|coming) (?:in )?(?:moving )?(?:straight )?down", "straight down onto"),
    "from the left side": ("from (?:the |its )?left(?: side)?",),
    "from the right side": ("from (?:the |its )?right(?: side)?",),
    "from the front": ("from (?:the )?front",),
    "from behind": ("from behind", "from the back"),
})

GRIPPER = _v("gripper", {
    "open": ("open", "opened"), "closing": ("closing", "closes"),
    "closed": ("closed", "holding", "holds", "grasped"), "opening": ("opening", "opens"),
}, compatible=(("closing", "closed"), ("open", "opening")))

COLOUR = _v("colour", {
    "red": ("red",), "blue": ("blue",), "yellow": ("yellow",), "green": ("green",),
    "white": ("white",), "black": ("black",), "orange": ("orange",), "purple": ("purple",),
    "wood with a red tip": ("wood(?:en)? with a red tip", "red[- ]tipped", "wooden"),
})

CATEGORY = _v("category", {
    "cube": ("cubes?",), "block": ("blocks?",), "bar": ("bars?", "sticks?"),
    "cup": ("cups?", "mugs?"), "bottle": ("bottles?",), "bowl": ("bowls?",),
    "plate": ("plates?",), "sphere": ("spheres?", "balls?"),
})

RELATION = _v("relation", {
    "on the table": ("on the table", "on the surface"),
    "inside the green zone": ("in(?:side|to)? the green (?:zone|area|square|target)",),
    "inside the left zone": ("in(?:side|to)? the left (?:zone|area|square)",),
    "inside the right zone": ("in(?:side|to)? the right (?:zone|area|square)",),
    "on top of the blue cube": ("on(?: top of)? the blue cube", "onto the blue cube"),
    "on top of the red cube": ("on(?: top of)? the red cube", "onto the red cube"),
    "lifted in the air": ("in the air", "lifted", "held up", "raised"),
}, compatible=(("on the table", "inside the green zone"), ("on the table", "inside the left zone"),
               ("on the table", "inside the right zone")))

POSE = _v("pose", {
    "standing upright, red tip up": ("upright,? (?:with )?(?:the )?red tip (?:pointing )?up",
                                     "red tip up"),
    "standing upright, red tip down": ("upright,? (?:with )?(?:the )?red tip (?:pointing )?down",
                                       "red tip down"),
    "lying flat": ("lying flat", "lies flat", "flat on the table", "lying down"),
    "tilted": ("tilted", "leaning"),
})

EFFECT = _v("effect", {
    "untouched": ("untouched", "not touched", "undisturbed", "stays in place", "does not move"),
    "displaced": ("displaced", "knock(?:s|ed)?", "bump(?:s|ed)?", "push(?:es|ed)? aside",
                  "moved"),
})

FAILURE = _v("failure", {
    "no failure": ("succeeds? (?:on|at) the first", "first attempt", "without (?:any )?failure"),
    "missed grasp": ("miss(?:es|ed)?(?: the)? grasp", "fails? to grasp", "misses", "slips? out",
                     "tries again", "retr(?:y|ies)", "second attempt"),
    "slippage": ("slips?", "slippage"),
    "drop": ("drops?", "falls?"),
})

ATTACHMENT = _v("attachment", {
    "held in the gripper": ("held", "in the gripper", "still holding", "still grasped"),
    "free": ("free", "released", "lets? go", "no longer held", "rests? on"),
})

MOTION = _v("motion", {
    "static": ("static", "stationary", "does not move", "fixed", "stays still"),
    "moving": ("moving", "moves", "drives", "rolls"),
})

VOCABS: dict[str, Vocab] = {v.name: v for v in (
    PRIMITIVE, ARM, END_EFFECTOR, DIRECTION, ROTATION, APPROACH, GRIPPER, COLOUR, CATEGORY,
    RELATION, POSE, EFFECT, FAILURE, ATTACHMENT, MOTION)}

NUMBER_WORDS = {"zero": 0, "none": 0, "one": 1, "once": 1, "two": 2, "twice": 2, "three": 3,
                "thrice": 3, "four": 4, "five": 5, "six": 6, "seven": 7, "eight": 8,
                "nine": 9, "ten": 10}


def vocab(name: str) -> Vocab:
    try:
        return VOCABS[name]
    except KeyError:
        raise KeyError(f"no bench vocabulary {name!r}; known: {sorted(VOCABS)}") from None


def direction_tokens(words: str) -> tuple[str, ...]:
    """The sim's direction phrase ('up and forward and left') -> ('up', 'forward', 'left')."""
    out = []
    for part in words.split(" and "):
        token = part.strip().split(" ")[0]
        if token in OPPOSITE:
            out.append(token)
    return tuple(out)
