"""A tilt the annotator split over two consecutive held steps is still one tilt for the
propagation gate's facts (the Pose misses of the clustering bench: 39 deg + 21 deg)."""

from __future__ import annotations

from finevla_pipeline.annotate.kinematic import KStep
from finevla_pipeline.review.label_facts import MIN_TILT_DEG, _held_rotation


def _step(i: int, axis: str | None, deg: float | None, direction: str | None = None) -> KStep:
    return KStep(start=10 * i, stop=10 * i + 10, start_s=i, end_s=i + 1, primitive="rotate",
                 actors=("main",), rotation_axis=axis, rotation_deg=deg,
                 rotation_direction=direction)


def test_split_tilt_counts_once_its_parts_pass_the_threshold() -> None:
    parts = [_step(0, "forward", 39.0), _step(1, "forward", 21.0)]
    assert 39.0 < MIN_TILT_DEG < 60.0
    assert _held_rotation(parts) == ("none", True)
    assert _held_rotation(parts[:1]) == ("none", False)


def test_small_tilts_about_different_axes_do_not_add_up() -> None:
    assert _held_rotation([_step(0, "forward", 30.0), _step(1, "lateral", 30.0)]) == (
        "none", False)


def test_yaw_keeps_its_sign_and_is_not_a_tilt() -> None:
    steps = [_step(0, "vertical", 50.0, "clockwise"), _step(1, "vertical", 10.0,
                                                            "counterclockwise")]
    rot, tilt = _held_rotation(steps)
    assert rot == "clockwise" and tilt is False
