"""The seven verification dimensions of SPEC §7 and the verdict vocabulary.

A reviewer gives every dimension one explicit verdict about the *draft*:

* ``pass``: the draft is right on this dimension,
* ``fail``: the draft is wrong on this dimension (fixed in the final steps, or the reason
  for a rejection),
* ``na``: the dimension does not apply to this episode (e.g. no contact happens).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Dimension:
    key: str
    label: str
    question: str


DIMENSIONS: tuple[Dimension, ...] = (
    Dimension("temporal_order", "Temporal order",
              "Do the steps happen in this order in the video, with nothing swapped?"),
    Dimension("object_identity", "Object identity",
              "Is every object named the one actually manipulated (type, colour, instance)?"),
    Dimension("actor_identity", "Actor identity",
              "Is the acting arm / hand / gripper the one named (left vs right)?"),
    Dimension("contact_region", "Contact region",
              "Is the part of the object touched or grasped described correctly?"),
    Dimension("motion_direction", "Motion direction",
              "Are directions (up, left, toward, away, rotate cw/ccw) right in the robot frame?"),
    Dimension("state_transition", "State transition",
              "Are the resulting states (open/closed, on/off, inside/on top) right?"),
    Dimension("hallucinated_events", "Hallucinated events",
              "Pass only if no step describes something that never happens in the video."),
)
DIMENSION_KEYS: tuple[str, ...] = tuple(d.key for d in DIMENSIONS)
VERDICTS: tuple[str, ...] = ("pass", "fail", "na")

# decisions as stored; the web form's "approve" becomes "corrected" when the steps changed
DECISIONS: tuple[str, ...] = ("approved", "corrected", "rejected")


class VerdictError(ValueError):
    """A decision that is not acceptable as submitted; the message says what is missing."""


def check_verdicts(verdicts: dict[str, str]) -> dict[str, str]:
    """Every dimension needs one explicit verdict from :data:`VERDICTS`; returns a clean copy."""
    unknown = sorted(set(verdicts) - set(DIMENSION_KEYS))
    if unknown:
        raise VerdictError(f"unknown verification dimension(s): {unknown}; "
                           f"expected {list(DIMENSION_KEYS)}")
    missing = [k for k in DIMENSION_KEYS if not verdicts.get(k)]
    if missing:
        raise VerdictError(f"no verdict for: {', '.join(missing)} (each of the seven dimensions "
                           "needs pass, fail or n/a)")
    bad = {k: v for k, v in verdicts.items() if v not in VERDICTS}
    if bad:
        raise VerdictError(f"verdicts must be one of {list(VERDICTS)}, got {bad}")
    return {k: verdicts[k] for k in DIMENSION_KEYS}
