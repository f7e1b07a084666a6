"""An arm displaced by contact (its measured pose moves, its command holds still) is not an
actor; the same motion commanded makes it a co-actor. The cause of the bimanual arm task's
96.8 % active-arm figure: the left arm, carrying the cube into the right zone, bumped the
idle right arm during its retreat and the right arm was reported as acting too."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from annotate_synth import PICK_PLACE, PICK_PLACE_PRIMS, Seg, eef_field_map, episode, to_frames

from finevla_pipeline.annotate.kinematic import annotate_signals, signals_from_frames


def _bumped(commanded: bool):
    """Left arm picks and places; the right arm is shoved 4 cm during the left's retreat."""
    sig = episode({"left": PICK_PLACE, "right": [Seg("move", (0, 0, 0), seconds=0.5)]})
    left = sig.arms["left"].eef
    n = len(sig.timestamps)
    up = np.flatnonzero(np.diff(left[:, 2]) > 1e-4)
    a, b = int(up[up > n * 0.8][0]), int(up[-1]) + 1  # the final retreat
    right = sig.arms["right"].eef.copy()
    shove = np.zeros((n, 3))
    shove[a:b, 1] = np.linspace(0, 0.04, b - a)
    shove[b:, 1] = 0.04
    right[:, :3] += shove
    hold = sig.arms["right"].eef.copy()  # the command never moved
    arm = replace(sig.arms["right"], eef=right, eef_cmd=right.copy() if commanded else hold)
    return replace(sig, arms={**sig.arms, "right": arm}), (a, b)


def test_a_pushed_arm_is_not_an_actor():
    sig, _ = _bumped(commanded=False)
    steps = annotate_signals(sig)
    assert [s.primitive for s in steps] == PICK_PLACE_PRIMS
    assert all(s.actors == ("left",) for s in steps), [(s.primitive, s.actors) for s in steps]


def test_the_same_motion_commanded_is_a_co_actor():
    sig, _ = _bumped(commanded=True)
    steps = annotate_signals(sig)
    retreat = steps[-1]
    assert retreat.primitive == "retreat" and retreat.actors == ("left", "right")
    # without commands (no action side) the measured motion decides, as before
    no_cmd = replace(sig, arms={k: replace(v, eef_cmd=None) for k, v in sig.arms.items()})
    assert annotate_signals(no_cmd)[-1].actors == ("left", "right")


def test_commands_come_from_the_action_columns():
    sig = episode({"left": PICK_PLACE, "right": PICK_PLACE})
    frames = to_frames(sig, 0)
    back = signals_from_frames(frames, eef_field_map(("left", "right")))
    for a in ("left", "right"):
        cmd = back.arms[a].eef_cmd
        assert cmd is not None and np.allclose(cmd[:-1], sig.arms[a].eef[1:])
