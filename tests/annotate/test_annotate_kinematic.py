"""The signal annotator on synthetic canonical trajectories whose facts are known."""

from __future__ import annotations

import itertools
import json
import re

import numpy as np
import pytest
from annotate_synth import (
    PICK_PLACE,
    PICK_PLACE_PRIMS,
    Seg,
    eef_field_map,
    episode,
    joint_field_map,
    to_frames,
)

from finevla_pipeline.annotate.kinematic import (
    ArmSignals,
    EpisodeSignals,
    annotate_signals,
    signals_from_frames,
)
from finevla_pipeline.annotate.render import skeleton_draft
from finevla_pipeline.annotate.schema import validate_draft

DIRECTION_WORDS = re.compile(r"\b(forward|backward|left|right|up|down|clockwise|"
                             r"counterclockwise|above|below)\b", re.IGNORECASE)


def prims(steps):
    return [s.primitive for s in steps]


@pytest.mark.parametrize("noise", [0.0, 0.001, 0.002])
def test_pick_place_facts(noise):
    sig = episode({"main": PICK_PLACE}, noise=noise, objects={"target": "red cube"})
    steps = annotate_signals(sig)
    assert prims(steps) == PICK_PLACE_PRIMS
    by = {s.primitive: s for s in steps}
    assert by["approach"].approach == "down"
    assert by["lift"].translation == ("up",)
    assert set(by["move"].translation) == {"forward", "left"}
    assert by["place"].translation == ("down",) and by["retreat"].translation == ("up",)
    assert by["move"].extent_m == pytest.approx(np.hypot(0.10, 0.15), abs=0.01)
    assert all(s.actors == ("main",) for s in steps)
    assert all(s.rotation_direction is None for s in steps)
    # spans are ordered, inside the episode, and do not overlap
    ends = [(s.start, s.stop) for s in steps]
    assert all(a < b for a, b in ends)
    assert all(b1 <= a2 for (_, b1), (a2, _) in itertools.pairwise(ends))
    d = skeleton_draft(sig.episode_id, steps)
    validate_draft(d)
    assert "red cube" in d.steps_json()["Step2"]


@pytest.mark.parametrize("yaw,direction", [(90, "counterclockwise"), (-90, "clockwise"),
                                           (45, "counterclockwise")])
def test_rotation_direction_and_angle(yaw, direction):
    segs = [Seg("move", (0, 0, -0.1)), Seg("close"), Seg("move", (0, 0, 0.1)),
            Seg("move", yaw_deg=yaw, seconds=1.5), Seg("move", (0, 0, -0.1)), Seg("open")]
    steps = annotate_signals(episode({"main": segs}))
    assert prims(steps) == ["approach", "grasp", "lift", "rotate", "place", "release"]
    rot = steps[3]
    assert (rot.rotation_axis, rot.rotation_direction) == ("vertical", direction)
    assert rot.rotation_deg == pytest.approx(abs(yaw), abs=3)


@pytest.mark.parametrize("final,expected", [((0, 0, -0.1), "down"), ((0, -0.1, 0), "right"),
                                            ((0, 0.1, 0), "left"), ((0.1, 0, 0), "forward")])
def test_approach_direction_is_the_last_travel_before_contact(final, expected):
    segs = [Seg("move", (0.05, 0.05, 0.05)), Seg("move", final), Seg("close"),
            Seg("move", (0, 0, 0.1))]
    steps = annotate_signals(episode({"main": segs}))
    g = prims(steps).index("grasp")
    assert steps[g - 1].primitive == "approach" and steps[g - 1].approach == expected
    assert all(s.approach is None for s in steps[:g - 1])


def test_retry_grasp_release_grasp():
    segs = [Seg("move", (0, 0, -0.1)), Seg("close"), Seg("open"), Seg("move", (0.02, 0, 0.03)),
            Seg("move", (0, 0, -0.03)), Seg("close"), Seg("move", (0, 0, 0.1))]
    steps = annotate_signals(episode({"main": segs}))
    assert prims(steps) == ["approach", "grasp", "release", "approach", "approach", "grasp",
                            "lift"]
    assert steps[2].failure == "missed_grasp" and not steps[1].retry
    assert steps[5].retry and steps[5].attempt == 2
    d = skeleton_draft("x/0", steps)
    validate_draft(d)
    assert "attempt 2" in d.steps_json()["Step6"]


def test_two_grasps_with_transport_are_not_retries():
    segs = PICK_PLACE + [Seg("move", (0, 0.1, -0.1)), Seg("close"), Seg("move", (0, 0, 0.1))]
    steps = annotate_signals(episode({"main": segs}))
    assert not any(s.retry or s.failure for s in steps)


def test_active_arm_is_the_one_that_moves():
    idle = [Seg("move", (0, 0, 0), seconds=0.5)]
    for arm, other in (("left", "right"), ("right", "left")):
        steps = annotate_signals(episode({arm: PICK_PLACE, other: idle}))
        assert prims(steps) == PICK_PLACE_PRIMS
        assert all(s.actors == (arm,) for s in steps) and all(not s.coordination for s in steps)
        d = skeleton_draft("x/0", steps)
        assert all(v["active_actor"]["actor"] == f"{arm}_arm" for v in d.slots_json().values())


def test_both_arms_acting_together_are_named_with_coordination():
    steps = annotate_signals(episode({"left": PICK_PLACE, "right": PICK_PLACE}))
    assert prims(steps) == PICK_PLACE_PRIMS
    assert all(s.actors == ("left", "right") for s in steps)
    assert all(s.coordination == "simultaneous" for s in steps)


def test_joint_only_states_no_directions():
    sig = episode({"main": PICK_PLACE})
    frames = to_frames(sig, 0, joint_only=True)
    jsig = signals_from_frames(frames, joint_field_map())
    assert jsig.arms["main"].eef is None and jsig.arms["main"].joints is not None
    steps = annotate_signals(jsig)
    assert "grasp" in prims(steps) and "release" in prims(steps)
    assert all(not s.translation and s.rotation_direction is None and s.approach is None
               for s in steps)
    d = skeleton_draft(jsig.episode_id, steps)
    validate_draft(d)
    text = json.dumps(d.steps_json())
    assert not DIRECTION_WORDS.search(text), text
    assert "trajectory_orientation" not in json.dumps(d.slots_json())
    assert "contact_approach" not in json.dumps(d.slots_json())


def test_signals_from_canonical_frames_round_trip():
    sig = episode({"main": PICK_PLACE})
    back = signals_from_frames(to_frames(sig, 3), eef_field_map())
    assert back.episode_id == "synth/3"
    np.testing.assert_allclose(back.arms["main"].eef, sig.arms["main"].eef)
    assert prims(annotate_signals(back)) == PICK_PLACE_PRIMS


def test_base_motion_only_when_a_base_signal_exists():
    sig = episode({"main": PICK_PLACE})
    assert all(s.base is None for s in annotate_signals(sig))
    n = len(sig.timestamps)
    moving = np.linspace(0, 1, n)[:, None] * np.array([[1.0, 0.0, 0.0]])
    with_base = EpisodeSignals(sig.episode_id, sig.timestamps, sig.arms, moving)
    assert {s.base for s in annotate_signals(with_base)} == {"moving"}


def test_still_episode_has_no_steps_and_no_gripper_is_fine():
    ts = np.arange(60) / 30.0
    eef = np.tile([0.4, 0, 0.3, 0, 0, 0, 1.0], (60, 1))
    sig = EpisodeSignals("x/0", ts, {"main": ArmSignals("main", eef=eef)})
    assert annotate_signals(sig) == []
