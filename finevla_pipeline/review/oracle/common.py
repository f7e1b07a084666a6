"""What every part of the oracle shares: its reviewer name, errors, tolerances and words."""

from __future__ import annotations

from dataclasses import dataclass

from finevla_policy.vocab import APPROACH_MOVE, OPPOSITE

ORACLE = "sim-oracle"
# The oracle's version, recorded on each of its decisions. Bump it whenever what the oracle
# judges, or how it corrects, changes: its decisions recorded under another version (or
# none: stores older than the version field) are reopened and reviewed again; decisions by
# people are never touched.
ORACLE_VERSION = "2026-12-15.2"
DEFAULT_FPS = 10.0

COLOURS = ("red", "blue", "green", "yellow", "white", "black", "orange", "purple", "wood",
           "wooden")
NOUNS = ("cube", "block", "bar", "zone", "drawer", "cup", "bottle", "box", "bowl")
NOUN_ALIASES = {"block": {"block", "prism"}, "cube": {"cube", "block"}, "bar": {"bar"}}
CONTACT_WORDS = ("top", "middle", "side", "sides", "bottom", "tip", "handle", "edge", "centre",
                 "center")
KEY_CLASSES = ("grasp", "release", "lift", "place", "rotate")

__all__ = ["APPROACH_MOVE", "COLOURS", "CONTACT_WORDS", "DEFAULT_FPS", "KEY_CLASSES",
           "NOUNS", "NOUN_ALIASES", "OPPOSITE", "ORACLE", "ORACLE_VERSION", "TOL", "OracleError", "Tolerances"]


@dataclass(frozen=True)
class Tolerances:
    """Where a draft may differ from the ground truth and still pass."""

    boundary_frames: int = 2  # a step's primitive may match GT steps this close to its span
    align_rotation_deg: float = 30.0  # yaw under this during an approach: not a rotation claim
    gt_rotation_deg: float = 10.0  # the GT's own threshold for naming a yaw rotation
    dominant_extent_m: float = 0.03  # a dominant draft direction absent from the GT fails above


TOL = Tolerances()


class OracleError(ValueError):
    pass
