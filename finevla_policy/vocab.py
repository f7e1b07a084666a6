"""The one vocabulary of direction words, shared by the sim ground truth, the signal
annotator (``annotate/kinematic.py``), the sim oracle and RoboFine-Bench (``bench/vocab.py``,
``bench/facts.py``; their surface forms and schema mappings stay there) (``finevla_policy`` imports nothing from ``finevla_pipeline``,
so both packages can import this module).

Frame: the robot's (base) frame, +x forward (away from the robot), +y left, +z up;
"clockwise" is as seen from above (a negative rotation about +z).
"""

from __future__ import annotations

import re
from typing import Any

# one (positive, negative) word pair per translation axis, in axis order x, y, z
TRANSLATION_AXES: tuple[tuple[str, str], ...] = (("forward", "backward"), ("left", "right"),
                                                 ("up", "down"))
DIRECTIONS: tuple[str, ...] = tuple(w for pair in TRANSLATION_AXES for w in pair)
# the order phrases name them in: vertical, then forward/backward, then left/right
DIRECTION_ORDER: tuple[str, ...] = tuple(w for i in (2, 0, 1) for w in TRANSLATION_AXES[i])
OPPOSITE: dict[str, str] = {**{a: b for a, b in TRANSLATION_AXES},
                            **{b: a for a, b in TRANSLATION_AXES}}
ROTATIONS: tuple[str, ...] = ("clockwise", "counterclockwise")
OPPOSITE_ROTATION: dict[str, str] = {"clockwise": "counterclockwise",
                                     "counterclockwise": "clockwise"}
# rotation axes as the signal annotator names them (rotation vector x, y, z)
ROTATION_AXES: tuple[str, ...] = ("forward", "lateral", "vertical")
ARMS: tuple[str, ...] = ("left", "right")
# the ground truth's approach phrase -> the direction the gripper moves in its final approach
APPROACH_MOVE: dict[str, str] = {"from above": "down", "from the left side": "right",
                                 "from the right side": "left", "from the front": "backward",
                                 "from behind": "forward", "from below": "up"}

_DIR_RE = re.compile(r"\b(" + "|".join(DIRECTIONS) + r")\b")


def norm_rotation(s: Any) -> str | None:
    """'counter-clockwise' / 'ccw' / 'anticlockwise' -> 'counterclockwise'; 'cw' ->
    'clockwise'; empty or 'none' -> None; anything else (a tilt description) -> 'other'."""
    t = str(s or "").lower().replace("-", "").replace(" ", "")
    if t in ("counterclockwise", "anticlockwise", "ccw"):
        return "counterclockwise"
    if t in ("clockwise", "cw"):
        return "clockwise"
    return None if t in ("", "none", "n/a") else "other"


def direction_words(words: Any) -> tuple[str, ...]:
    """The direction words of a list or of a phrase ('up and backward (toward the robot)'),
    in order, each once."""
    if isinstance(words, (list, tuple)):
        return tuple(str(w) for w in words)
    out: list[str] = []
    for w in _DIR_RE.findall(str(words or "").lower()):
        if w not in out:
            out.append(w)
    return tuple(out)


def displacement_words(d: Any, eps: float = 0.01) -> tuple[str, ...]:
    """A displacement (x, y, z in the robot frame, m) -> its direction words, vertical
    first, then forward/backward, then left/right; axes under ``eps`` are not named."""
    order = (2, 0, 1)
    return tuple(TRANSLATION_AXES[i][0 if float(d[i]) > 0 else 1] for i in order
                 if abs(float(d[i])) > eps)
