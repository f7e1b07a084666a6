"""Every registered env id x variant makes, resets twice with one seed to the same state, steps."""

from __future__ import annotations

import numpy as np
import pytest

from finevla_policy.sim.tasks import TASKS

pytestmark = pytest.mark.sim

CASES = [(t.env_id, v.name) for t in TASKS for v in t.variants]


def _state(env) -> np.ndarray:
    u = env.unwrapped
    parts = [u.object_pose(o) for o in u.object_names] + [u.tcp_pose(a) for a in u.arm_names]
    parts += [u.zone_xy(z) for z in u.zone_names]
    parts += [a.robot.get_qpos()[0].cpu().numpy() for a in u.arm_agents().values()]
    return np.concatenate(parts)


@pytest.mark.parametrize("env_id,variant", CASES)
def test_make_reset_step(env_id, variant):
    from finevla_policy.sim.envs import make_env

    env = make_env(env_id, variant, seed=3)
    try:
        a = _state(env)
        env.step(env.action_space.sample())
        env.reset(seed=3)
        b = _state(env)
        np.testing.assert_allclose(a, b, atol=1e-6)
        env.reset(seed=4)
        assert not np.allclose(_state(env), a)
        _, _, _, _, info = env.step(env.action_space.sample())
        assert not bool(info["success"][0])
    finally:
        env.close()


def test_variants_share_the_scene():
    from finevla_policy.sim.envs import make_env

    states = []
    for v in ("red", "blue"):
        env = make_env("color", v, seed=11)
        states.append(_state(env))
        env.close()
    np.testing.assert_allclose(states[0], states[1], atol=1e-6)


def test_unknown_variant_and_camera_are_named():
    from finevla_policy.sim.envs import make_env

    with pytest.raises(KeyError, match="no variant 'green'"):
        make_env("color", "green")
    with pytest.raises(ValueError, match="unknown camera"):
        make_env("color", cameras=["nope"])
