"""The premise of benchmarks/bench_eval.py's baseline: replaying the actions the eval loop
sent, from the same scene seed, is the same rollout (the same physics, contacts and IK), so
its ``env.step`` time is the env's own time in that rollout. No timing is asserted here
(speed is the benchmark's job)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

pytestmark = [pytest.mark.sim, pytest.mark.slow]
BENCH = Path(__file__).resolve().parents[2] / "benchmarks" / "bench_eval.py"


def _bench():
    spec = importlib.util.spec_from_file_location("bench_eval", BENCH)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_replay_of_the_loop_actions_is_the_same_rollout():
    from finevla_policy.sim.envs import make_env

    be = _bench()
    policy = be.random_policy("flow")
    loop_env = be._Recorder(make_env(be.TASK))
    loop = be.bench_loop(loop_env, policy, 24)
    replay_env = make_env(be.TASK)
    wall, cpu = be.bench_env(replay_env, loop["actions"], loop["seed"], 24, loop["variant"])
    assert loop["steps"] == len(loop["actions"]) == 24 and wall > 0 and cpu > 0
    a, b = loop_env.unwrapped, replay_env.unwrapped
    np.testing.assert_allclose(b.tcp_pose("main"), a.tcp_pose("main"), atol=1e-6)
    for name in a.object_names:
        np.testing.assert_allclose(b.object_pose(name), a.object_pose(name), atol=1e-6)
    np.testing.assert_allclose(b.agent.robot.get_qpos().numpy(), a.agent.robot.get_qpos().numpy(),
                               atol=1e-6)
    # the random policy really moved the arm: a replay of nothing would not match this
    start = make_env(be.TASK)
    start.unwrapped.variant = a.variant
    start.reset(seed=loop["seed"])
    assert np.abs(start.unwrapped.tcp_pose("main") - a.tcp_pose("main")).max() > 1e-3
    for e in (loop_env.env, replay_env, start):
        e.close()
