"""A rotation claim where the ground truth splits its steps elsewhere: the tail of the
approach's turn falls inside the draft's descent step, whose own GT step records no
rotation (a claim of 30 degrees or more: smaller ones while reaching are alignment). The
recorded TCP over the step's span decides: the turn it shows is right, the opposite one
(or one the track does not show) is wrong."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from test_review_oracle import good, truth

from finevla_pipeline.review import oracle

FRAMES = 54  # PICK_PLACE ends at frame 54; the draft's Step2 spans 1.0-1.4 s = frames 10-14


def _tcp(turn_deg: float) -> dict[str, np.ndarray]:
    """A still TCP that turns ``turn_deg`` about the vertical over frames 10-14."""
    yaw = np.clip((np.arange(FRAMES) - 10) / 4, 0, 1)[:, None] * turn_deg
    quat = Rotation.from_euler("z", yaw, degrees=True).as_quat()  # x y z w, as recorded
    return {"main": np.hstack([np.zeros((FRAMES, 3)), quat])}


def _descent_turning(direction: str, deg: float = 40.0):
    steps, slots = good()
    steps["Step2"] = steps["Step2"].rstrip(".") + (
        f", rotating {direction} about the vertical axis by about {deg:.0f} degrees.")
    slots["Step2"]["trajectory_orientation"].update(
        rotation_direction=direction, rotation_axis="vertical", rotation_angle_deg=deg)
    return steps, slots


def test_the_good_draft_is_approved_with_its_recorded_track() -> None:
    t = truth()
    t.tcp = _tcp(40.0)
    j, c = oracle.review_draft(*good(), t)
    assert c is None, [f.message for f in j.findings]


@pytest.mark.parametrize("slots_too", [True, False])
def test_a_turn_the_recorded_track_shows_is_right(slots_too: bool) -> None:
    steps, slots = _descent_turning("counterclockwise")
    t = truth()
    t.tcp = _tcp(40.0)
    j, c = oracle.review_draft(steps, slots if slots_too else _spans_only(slots), t)
    assert c is None, [f.message for f in j.findings]


@pytest.mark.parametrize("turn_deg", [-40.0, 0.0, 5.0])
def test_a_turn_the_recorded_track_does_not_show_is_wrong(turn_deg: float) -> None:
    steps, slots = _descent_turning("counterclockwise")
    t = truth()
    t.tcp = _tcp(turn_deg)
    j, _ = oracle.review_draft(steps, slots, t)
    assert "motion_direction" in j.failed


def test_without_a_recorded_track_the_gt_steps_decide() -> None:
    steps, slots = _descent_turning("counterclockwise")
    j, _ = oracle.review_draft(steps, slots, truth())  # no tcp: the descent has no rotation
    assert "motion_direction" in j.failed


def _spans_only(slots: dict) -> dict:
    return {k: {"_span_s": v["_span_s"]} for k, v in slots.items()}
