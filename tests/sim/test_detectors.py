"""Factor detectors on hand-made sim logs (closed-form cases, no SAPIEN)."""

from __future__ import annotations

import numpy as np
import pytest

from finevla_policy.sim import detectors as D


def _quat_z(yaw):
    return np.stack([np.zeros_like(yaw), np.zeros_like(yaw), np.sin(yaw / 2), np.cos(yaw / 2)], -1)


def _log(tcp_path, obj_z=None, yaw=None, grasp_from=None, arms=("main",), objs=("a", "b")):
    T = len(tcp_path)
    tcp = np.zeros((T, len(arms), 7))
    tcp[:, 0, :3] = tcp_path
    tcp[:, :, 6] = 1
    obj = np.zeros((T, len(objs), 7))
    obj[:, :, 2] = 0.02
    obj[:, :, 6] = 1
    if obj_z is not None:
        obj[:, 0, 2] = obj_z
    if yaw is not None:
        obj[:, 0, 3:] = _quat_z(yaw)
    grasp = np.zeros((T, len(arms), len(objs)), bool)
    if grasp_from is not None:
        grasp[grasp_from:, 0, 0] = True
    return D.SimLog(arms=arms, objects=objs, tcp=tcp, obj=obj, grasp=grasp)


def test_approach_from_above_and_from_the_left():
    down = np.linspace([0, 0, 0.2], [0, 0, 0.03], 10)
    assert D.classify_approach(down) == "top"
    from_left = np.concatenate([np.linspace([0, 0.2, 0.3], [0, 0.15, 0.06], 6),
                                np.linspace([0, 0.15, 0.06], [0, 0.0, 0.06], 8)])
    assert D.classify_approach(from_left) == "left"
    assert D.classify_approach(from_left * [1, -1, 1]) == "right"
    # frames standing still while the fingers close do not hide the approach
    path = np.concatenate([from_left, np.repeat(from_left[-1:], 5, axis=0)])
    log = _log(path, grasp_from=len(path) - 2)
    assert D.approach_direction(log, "a") == "left"
    assert D.approach_direction(_log(path), "a") is None


def test_signed_rotation_is_unwrapped():
    yaw = np.linspace(2.5, 2.5 + np.radians(100), 30)  # crosses +pi
    log = _log(np.zeros((30, 3)), yaw=(yaw + np.pi) % (2 * np.pi) - np.pi)
    assert D.rotation_angle_deg(log, "a") == pytest.approx(100, abs=1e-6)
    log = _log(np.zeros((30, 3)), yaw=-np.linspace(0, np.radians(90), 30))
    assert D.rotation_angle_deg(log, "a") == pytest.approx(-90, abs=1e-6)


def test_lifted_object_and_active_arm():
    T = 20
    z = np.concatenate([np.full(10, 0.02), np.linspace(0.02, 0.12, 10)])
    path = np.linspace([0, 0, 0.2], [0.1, 0, 0.1], T)
    log = _log(path, obj_z=z, grasp_from=9, arms=("left", "right"))
    assert D.lifted_object(log) == "a"
    assert D.active_arm(log) == "left" and D.moved_arms(log) == ["left"]
    assert D.lifted_object(_log(path)) is None


def test_subgoals_are_ordered_with_partial_credit():
    T = 20
    z = np.concatenate([np.full(10, 0.02), np.linspace(0.02, 0.12, 10)])
    log = _log(np.linspace([0, 0, 0.2], [0, 0, 0.03], T), obj_z=z, grasp_from=9,
               objs=("red_cube", "blue_cube"))
    log.zones = {"zone": np.array([0.5, 0.5])}
    goals = D.subgoals("FineVLA-Color-v1", {"target": "red_cube"}, log)
    assert [g.done for g in goals] == [True, True, False, False]  # never placed nor released
    assert D.partial_credit(goals) == 0.5
    wrong = D.subgoals("FineVLA-Color-v1", {"target": "blue_cube"}, log)
    assert D.partial_credit(wrong) == 0.0
    assert [g.critical for g in goals] == [True, False, False, False]  # the right cube


def test_pose_classes_of_the_long_axis():
    from scipy.spatial.transform import Rotation

    flat = Rotation.from_euler("z", 1.2).as_quat()
    assert D.classify_pose(flat) == "lying" and D.long_axis_tilt_deg(flat) == pytest.approx(90)
    for sign in (1, -1):  # red tip up or down: both stand
        up = Rotation.from_euler("ZY", [0.7, sign * np.pi / 2]).as_quat()
        assert D.classify_pose(up) == "upright"
    assert D.classify_pose(Rotation.from_euler("y", np.radians(45)).as_quat()) == "tilted"
    assert D.classify_pose(Rotation.from_euler("y", np.radians(80)).as_quat()) == "upright"


def test_pose_subgoals_mark_the_pose_critical():
    from scipy.spatial.transform import Rotation

    T = 20
    z = np.concatenate([np.full(8, 0.02), np.full(8, 0.12), np.full(4, 0.02)])
    log = _log(np.linspace([0, 0, 0.2], [0, 0, 0.03], T), obj_z=z, grasp_from=7, objs=("bar",))
    log.grasp[16:] = False
    log.zones = {"zone": np.zeros(2)}
    log.obj[-1, 0, 3:] = Rotation.from_euler("z", 0.3).as_quat()  # lying in the zone
    lying = D.subgoals("FineVLA-Pose-v1", {"pose": "lying"}, log)
    assert [g.done for g in lying] == [True] * 5 and [g.critical for g in lying][3]
    upright = D.subgoals("FineVLA-Pose-v1", {"pose": "upright"}, log)
    assert [g.done for g in upright] == [True, True, True, False, False]
    assert D.detect_factors("FineVLA-Pose-v1", log)["final_pose"] == "lying"
