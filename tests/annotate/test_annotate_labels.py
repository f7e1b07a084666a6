"""Label errors of issue 14 (items 4 and 5), pinned on signals whose facts are known:

- an empty hand closing after the arm let go (the hand returning to rest) is not a grasp;
- an empty hand opening is not a release (no ``primitive: release`` in its slots);
- a slow teleoperated opening lets go where the measured hand has opened, not where the
  command began;
- a joint-only carry ends with a put-down step before the release;
- the stacking relation ("on top of the blue cube") from the privileged landmarks, and a
  grasp worded "around" the object, so no text reads as set down "on" the grasped cube;
- a head or torso is not an arm ("Both arms moves"), and plural subjects take plural verbs;
- the sim ground truth records the tilt's own axis (not the vertical).
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from annotate_synth import FPS, PICK_PLACE, episode
from scipy.spatial.transform import Rotation

from finevla_pipeline.annotate.kinematic import ArmSignals, EpisodeSignals, KStep, annotate_signals
from finevla_pipeline.annotate.render import skeleton_draft, step_text
from finevla_pipeline.annotate.schema import validate_draft

REST, OPEN, HELD = 0.6, 0.2, 0.5  # canonical hand levels (0 = open): rest, open, on the object


def _ramp(a: float, b: float, n: int) -> np.ndarray:
    s = np.linspace(0, 1, n)
    return a + (b - a) * (10 * s**3 - 15 * s**4 + 6 * s**5)


def _humanoid_pick(release_lag_s: float = 0.6):
    """A G1-like joint-only pick: rest-closed hand opens, approach, close on the object (the
    fingers stall at HELD), carry (joint 0), lower (joint 3), a slow opening whose measured
    side lags the command by ``release_lag_s``, return towards the start pose, and the hand
    closing back to rest with nothing in it. Returns the signals and the key times (s)."""
    t = np.arange(0, 11.0, 1 / FPS)
    q = np.zeros((len(t), 7))
    cmd, meas = np.full(len(t), REST), np.full(len(t), REST)

    def span(a, b):
        return (t >= a) & (t < b)

    def move(a, b, joint, delta):
        m = span(a, b)
        q[m, joint] += _ramp(0, delta, int(m.sum()))
        q[t >= b, joint] += delta

    move(1.0, 3.0, 1, 0.6)  # approach
    move(3.6, 5.0, 0, -0.5)  # lift and carry
    move(5.0, 6.2, 3, 0.4)  # lower: the put-down
    move(8.4, 10.0, 1, -0.6)  # back towards the start
    move(8.4, 10.0, 0, 0.5)
    move(8.4, 10.0, 3, -0.4)
    for a, b, lvl_from, lvl_to, lag in ((1.2, 1.6, REST, OPEN, 0.1), (3.0, 3.5, OPEN, HELD, 0.1),
                                        (6.6, 8.1, HELD, OPEN, release_lag_s),
                                        (9.6, 10.1, OPEN, REST, 0.1)):
        m = span(a, b)
        cmd[m], cmd[t >= b] = _ramp(lvl_from, lvl_to + (0.05 if lvl_to == HELD else 0),
                                    int(m.sum())), lvl_to + (0.05 if lvl_to == HELD else 0)
        mm = span(a + lag, b + lag)
        meas[mm], meas[t >= b + lag] = _ramp(lvl_from, lvl_to, int(mm.sum())), lvl_to
    arm = ArmSignals("right", joints=q, joints_cmd=q.copy(), gripper=meas, gripper_cmd=cmd,
                     effector="hand")
    idle = ArmSignals("left", joints=np.zeros((len(t), 7)), gripper=np.full(len(t), REST),
                      gripper_cmd=np.full(len(t), REST), effector="hand")
    sig = EpisodeSignals("g1like/0", t, {"left": idle, "right": arm})
    opened = 8.1 + release_lag_s  # the measured hand is fully open here
    return sig, {"lower": (5.0, 6.2), "let_go": opened - 0.3, "cmd_open": 6.6}


def _slots(steps: list[KStep]) -> list[dict]:
    return list(skeleton_draft("x/0", steps).slots_json().values())


def test_no_phantom_grasp_after_the_last_release():
    sig, _ = _humanoid_pick()
    steps = annotate_signals(sig)
    prims = [s.primitive for s in steps]
    assert prims.count("grasp") == 1 and prims.count("release") == 1, prims
    last = prims.index("release")
    assert "grasp" not in prims[last:] and "close" in prims[last:], prims
    close = steps[prims.index("close", last)]
    assert close.empty and step_text(close) == "The right arm closes its hand."
    after = steps[last + 1:]
    assert not any(s.gripper_state == "closed" for s in after if s.primitive != "close")
    assert not any("object" in step_text(s) and s.primitive == "move" for s in after)


def test_an_empty_open_or_close_is_no_release_or_grasp_in_the_slots():
    sig, _ = _humanoid_pick()
    steps = annotate_signals(sig)
    draft = skeleton_draft("x/0", steps)
    validate_draft(draft)
    for s, sl in zip(steps, _slots(steps), strict=True):
        prim = sl["action_sequence"]["primitive"]
        if s.primitive in ("open", "close"):
            assert prim == "other" and s.empty, (s, sl)
            assert "object" not in step_text(s)
        if prim == "release":
            assert s.primitive == "release" and not s.empty
    assert steps[0].primitive in ("open", "approach")
    assert [s.primitive for s in steps if s.primitive in ("open", "close")] == ["open", "close"]


@pytest.mark.parametrize("lag", [0.3, 0.6, 1.0])
def test_slow_opening_lets_go_where_the_measured_hand_opens(lag):
    sig, when = _humanoid_pick(release_lag_s=lag)
    rel = next(s for s in annotate_signals(sig) if s.primitive == "release")
    assert abs(rel.start_s - when["let_go"]) <= 0.25, (rel.start_s, when)
    assert rel.start_s - when["cmd_open"] > 1.0  # not at the command's onset
    assert rel.command is not None and sig.timestamps[rel.command] < rel.start_s


def test_joint_only_carry_ends_with_a_put_down_before_the_release():
    sig, when = _humanoid_pick()
    steps = annotate_signals(sig)
    i = next(k for k, s in enumerate(steps) if s.primitive == "release")
    place = steps[i - 1]
    assert place.primitive == "place" and place.gripper_state == "closed"
    lo, hi = when["lower"]
    assert abs(place.start_s - lo) <= 0.5 and place.end_s >= hi - 0.3  # the lowering
    assert step_text(place) == "The right arm places the object."  # no invented direction
    assert steps[i - 2].primitive == "move" and steps[i - 2].end_s < place.start_s


def test_stack_relation_comes_from_the_landmark_under_the_release():
    # PICK_PLACE ends its carry at start + (0.15, 0.15, -0.10): put a cube under it
    base = episode({"main": PICK_PLACE}, objects={"target": "red cube"})
    release_xy = base.arms["main"].eef[-1, :2]
    for marks, want in (({"blue cube": (*release_xy, 0.13)}, "blue cube"),
                        ({"blue cube": (release_xy[0] + 0.2, release_xy[1], 0.13)}, None)):
        sig = EpisodeSignals(base.episode_id, base.timestamps, base.arms, None,
                             base.objects, marks)
        steps = annotate_signals(sig)
        onto = [s for s in steps if s.onto]
        assert [s.onto for s in onto] == ([want] if want else [])
        texts = skeleton_draft("x/0", steps).steps_json()
        grasp = next(t for t in texts.values() if "closes" in t)
        assert grasp == "The arm closes its gripper around the red cube."
        if want:
            assert onto[0].primitive == "place"
            assert step_text(onto[0]).endswith("the red cube down about 10 cm on top of the "
                                               "blue cube.")
            slot = _slots(steps)[steps.index(onto[0])]
            assert slot["final_configuration"] == {"relation": "on top of the blue cube"}
        else:
            assert "on top of" not in json.dumps(texts)


def test_a_head_is_not_an_arm_and_plural_subjects_agree():
    t = np.arange(0, 3.0, 1 / FPS)
    turn = np.zeros((len(t), 2))
    turn[:, 0] = _ramp(0, 0.8, len(t))
    reach = np.zeros((len(t), 7))
    reach[:, 1] = _ramp(0, 0.7, len(t))
    arm = ArmSignals("right", joints=reach)
    head = ArmSignals("head", joints=turn)
    both = annotate_signals(EpisodeSignals("r2/0", t, {"head": head, "right": arm}))
    assert both and all(set(s.actors) == {"head", "right"} for s in both)
    txt = step_text(both[0])
    assert txt.startswith("The right arm and the head move"), txt
    assert "Both arms" not in txt and "moves" not in txt
    sl = _slots(both)[0]
    assert sl["active_actor"]["actor"] == "right_arm" and "coordination" not in sl["active_actor"]
    assert sl["body_motion"]["torso"] == "head moving"
    alone = annotate_signals(EpisodeSignals("r2/1", t, {"head": head}))
    assert step_text(alone[0]).startswith("The head moves")
    assert "active_actor" not in _slots(alone)[0]
    validate_draft(skeleton_draft("r2/1", alone))
    two = KStep(0, 1, 0.0, 1.0, "grasp", ("left", "right"), effector="gripper")
    assert step_text(two) == "Both arms close their grippers around the object."
    lift = KStep(0, 1, 0.0, 1.0, "lift", ("left", "right"), gripper_state="closed",
                 translation=("up",), extent_m=0.1)
    assert step_text(lift) == "Both arms lift the object up about 10 cm."


def test_sim_ground_truth_records_the_tilt_axis():
    from finevla_policy.sim.facts import rotation_about_axis

    down = Rotation.from_euler("y", 180, degrees=True)
    for axis_vec, name in (((1, 0, 0), "forward"), ((0, 1, 0), "lateral"), ((0, 0, 1), "vertical")):
        for deg in (-80.0, 80.0):
            turn = Rotation.from_rotvec(np.radians(deg) * np.asarray(axis_vec, float))
            axis, got = rotation_about_axis(down.as_quat(), (turn * down).as_quat())
            assert axis == name and got == pytest.approx(deg, abs=1e-6)


# When the frames show it (contact sheets of the main camera, 0.2 s tiles, looked at by a
# person; docs/annotation.md has the table): the hand off the bottle, and the bottle resting
# on the table. Episodes 3, 6 and 9 of the shared G1 recordings (the ones the tests use).
G1_FRAMES = {3: {"release": 8.4, "rests": 7.0}, 6: {"release": 8.5, "rests": 7.0},
             9: {"release": 9.2, "rests": 7.7}}


@pytest.mark.parametrize("ep", sorted(G1_FRAMES))
def test_real_g1_drafts_match_their_frames(g1_v21, ep):
    from test_annotate_drafts import _g1_canonical

    from finevla_pipeline.annotate.kinematic import signals_from_frames

    frames, fm = _g1_canonical(g1_v21, ep)
    steps = annotate_signals(signals_from_frames(frames, fm))
    prims = [s.primitive for s in steps]
    last = len(prims) - 1 - prims[::-1].index("release")
    assert prims.count("grasp") == 1 and "grasp" not in prims[last:], prims
    rel, place = steps[last], steps[last - 1]
    seen = G1_FRAMES[ep]
    assert abs(rel.start_s - seen["release"]) <= 0.5, (rel.start_s, seen)
    assert place.primitive == "place" and place.start_s <= seen["rests"] <= place.end_s + 0.5
    for s, sl in zip(steps, _slots(steps), strict=True):
        assert (sl["action_sequence"]["primitive"] == "release") == (s.primitive == "release")


def test_sim_ground_truth_yaw_follows_the_closing_axis_when_the_hand_points_sideways():
    """The side approach turns a down-pointing hand to point right: the fingers' closing
    axis turns about 90 degrees counterclockwise (seen from above), whatever the few degrees
    of jitter; the quaternion's Euler yaw (what the facts used) jumps by 180 degrees with
    them, since the hand's x axis points straight down."""
    import math

    from finevla_policy.sim.facts import _closing_heading_deg, _yaw_deg
    from finevla_policy.sim.programs import _side_quat
    from finevla_policy.sim.scripted import down_quat

    down = down_quat(0.0)
    turns, eulers = [], []
    for jitter in (-3.0, 0.5, 3.0):
        for tilt in (-2.0, 2.0):
            side = (Rotation.from_quat(_side_quat(0.0, jitter))
                    * Rotation.from_euler("x", math.radians(tilt))).as_quat()
            turns.append((_closing_heading_deg(side) - _closing_heading_deg(down) + 180) % 360
                         - 180)
            eulers.append((_yaw_deg(side) - _yaw_deg(down) + 180) % 360 - 180)
    assert all(80 <= t <= 100 for t in turns), turns
    assert max(eulers) - min(eulers) > 170, eulers  # the old reading: meaningless here
