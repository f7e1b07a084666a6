"""The evaluation's fast sim log equals the suite's ``StepLogger`` step by step, on real
ManiSkill rollouts of the scripted demo controller that grasp (one arm and two arms)."""

from __future__ import annotations

import numpy as np
import pytest

from finevla_pipeline.assets.evaluate import sim_adapter
from finevla_pipeline.config import load_preset
from finevla_policy.eval import EvalConfig
from finevla_policy.eval.doubles import ScriptedPolicyDouble
from finevla_policy.eval.runner import plan_trials
from finevla_policy.eval.sim_io import env_actions, observe
from finevla_policy.eval.steplog import EvalStepLogger, grasp_matrix
from finevla_policy.sim.evaluate import StepLogger
from finevla_policy.sim.tasks import get_task

pytestmark = [pytest.mark.sim, pytest.mark.slow]


@pytest.mark.parametrize("task,preset,steps", [("color", "maniskill_panda_eef", 90),
                                                ("arm", "maniskill_two_panda_eef", 90)])
def test_fast_log_equals_step_logger_on_grasping_rollouts(task, preset, steps):
    from finevla_policy.sim.envs import make_env

    adapter = sim_adapter(load_preset(preset))
    spec = plan_trials([task], 1, cfg=EvalConfig(modes=("fg",)))[0]
    env = make_env(spec.task)
    u = env.unwrapped
    u.variant = get_task(spec.task).variant(spec.variant)
    double = ScriptedPolicyDouble(state_dim=len(adapter.state_fn(*observe(u))),
                                  action_dim=8 * len(u.arm_names))
    double.begin_episode(spec, 8)
    env.reset(seed=spec.scene_seed)
    ref, fast = StepLogger(env), EvalStepLogger(env)
    ref(), fast()
    assert not grasp_matrix(u).any()  # before the first step, as env.is_grasping
    for _ in range(steps // 8):
        state = adapter.state_fn(*observe(u))
        chunk = double.predict_chunk(state, spec.instruction)[:8]
        for a in env_actions(u, np.stack([adapter.action_fn(c, state) for c in chunk])):
            env.step(a)
            ref(), fast()
    double.close()
    r, f = ref.log(), fast.log()
    env.close()
    assert r.grasp.any(), "the scripted rollout never grasped: the test would prove nothing"
    assert (~r.grasp).any()
    np.testing.assert_array_equal(f.grasp, r.grasp)
    np.testing.assert_array_equal(f.tcp, r.tcp)
    np.testing.assert_array_equal(f.obj, r.obj)
    assert f.arms == r.arms and f.objects == r.objects and f.zones.keys() == r.zones.keys()

