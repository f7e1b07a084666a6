"""Scripted demos succeed and the factor detectors agree with the scripted labels.

Small on purpose (one demo per variant plus a forced retry); the >= 95 % figure per variant
is measured by ``finevla sim success --episodes 40`` (see docs/sim.md).
"""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest

from finevla_policy.sim.tasks import TASKS

pytestmark = pytest.mark.sim


@pytest.mark.parametrize("task", TASKS, ids=lambda t: t.name)
def test_one_demo_per_variant(task):
    from finevla_policy.sim.envs import make_env
    from finevla_policy.sim.evaluate import agreement
    from finevla_policy.sim.facts import DIMENSIONS, episode_labels, step_records
    from finevla_policy.sim.rollout import run_demo
    from finevla_policy.sim.scripted import sample_strategy

    env = make_env(task.env_id)
    try:
        for vi, var in enumerate(task.variants):
            st = sample_strategy(task, var, np.random.default_rng((7, vi)), retry_rate=0.0)
            demo = run_demo(env, var, 100 + vi, strategy=st)
            assert demo.success, (task.env_id, var.name, demo.detected)
            agree = agreement(episode_labels(demo), demo.detected)
            assert all(agree.values()), (task.env_id, var.name, agree, demo.detected)
            steps = step_records(demo)
            assert steps[0]["start"] == 0 and steps[-1]["end"] == demo.length
            assert all(a["end"] == b["start"] for a, b in itertools.pairwise(steps))
            assert all(set(s["facts"]) == set(DIMENSIONS) for s in steps)
    finally:
        env.close()


def test_missed_grasp_is_retried_and_counted():
    from finevla_policy.sim.envs import make_env
    from finevla_policy.sim.facts import episode_labels, step_records
    from finevla_policy.sim.rollout import run_demo
    from finevla_policy.sim.scripted import sample_strategy
    from finevla_policy.sim.tasks import get_task

    task = get_task("stack")
    env = make_env(task.env_id)
    try:
        st = sample_strategy(task, task.variants[0], np.random.default_rng(5))
        demo = run_demo(env, "red_on_blue", 5, strategy=dataclasses.replace(st, retry=True))
    finally:
        env.close()
    names = [s.name for s in demo.steps]
    assert "retry" in names and names.count("grasp") == 2
    assert demo.success and demo.detected["grasp_attempts"] == 2
    assert episode_labels(demo)["grasp_attempts"] == 2
    retry = step_records(demo)[names.index("retry")]["facts"]["failure_recovery"]
    assert retry["failure_type"] == "missed grasp" and retry["retry"]


def test_pose_variants_end_in_different_poses_in_one_scene():
    from finevla_policy.sim.envs import make_env
    from finevla_policy.sim.facts import step_records
    from finevla_policy.sim.rollout import run_demo
    from finevla_policy.sim.scripted import sample_strategy
    from finevla_policy.sim.tasks import get_task

    task = get_task("pose")
    env = make_env(task.env_id)
    try:
        demos = {}
        for var in task.variants:
            st = sample_strategy(task, var, np.random.default_rng(3), retry_rate=0.0)
            demos[var.name] = run_demo(env, var, 21, strategy=st)
    finally:
        env.close()
    up, flat = demos["upright"], demos["lying"]
    np.testing.assert_allclose(up.objects[0], flat.objects[0], atol=1e-6)  # same scene
    assert up.success and flat.success
    assert up.detected["final_pose"] == "upright" and flat.detected["final_pose"] == "lying"
    assert up.objects[-1, 0, 2] == pytest.approx(0.05, abs=0.006)
    assert flat.objects[-1, 0, 2] == pytest.approx(0.02, abs=0.006)
    names = [s.name for s in up.steps]
    assert "tilt" in names and "tilt" not in [s.name for s in flat.steps]
    last_up = step_records(up)[-1]["facts"]["final_configuration"]
    last_flat = step_records(flat)[-1]["facts"]["final_configuration"]
    assert last_up["pose"].startswith("standing upright, red tip ")
    assert last_flat["pose"].startswith("lying flat")
    assert last_up["relation"] == last_flat["relation"] == "inside the green zone"
    tilt = step_records(up)[names.index("tilt")]["facts"]["trajectory_orientation"]
    assert tilt["rotation_angle_deg"] > 45  # the TCP lags its target at the step's last frame
