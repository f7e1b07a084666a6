"""A camera policy in the closed loop: the runner makes the env with the policy's cameras and
each chunk is predicted from that step's image (a real smoke checkpoint trained on scripted
demos with a 64 px camera and the small CNN; real ManiSkill envs)."""

from __future__ import annotations

import pytest
from smoke_checkpoint import train_smoke_checkpoint

from finevla_pipeline.assets.evaluate import sim_adapter
from finevla_pipeline.config import load_preset
from finevla_policy import load_policy
from finevla_policy.eval import EvalConfig
from finevla_policy.eval.rollout import run_trial
from finevla_policy.eval.runner import plan_trials, run_trials
from finevla_policy.sim.envs import make_env

pytestmark = [pytest.mark.sim, pytest.mark.slow]
ADAPTER = sim_adapter(load_preset("maniskill_panda_eef"))
CFG = EvalConfig(exec_steps=4, modes=("fg",), max_steps=12, settle_steps=0)


class _Recorder:
    """Wraps the real policy and records the images it was given (a spy, not a double:
    every call goes to the real ``predict_chunk``)."""

    def __init__(self, policy):
        self._p, self.seen = policy, []
        self.cameras, self.image_size = policy.cameras, policy.image_size
        self.chunk_len, self.exec_horizon = policy.chunk_len, policy.exec_horizon

    def predict_chunk(self, state, instruction, **kw):
        self.seen.append({c: im.shape for c, im in (kw.get("images") or {}).items()})
        return self._p.predict_chunk(state, instruction, **kw)


@pytest.fixture(scope="module")
def camera_ckpt(tmp_path_factory):
    out = tmp_path_factory.mktemp("cam") / "ckpt"
    return train_smoke_checkpoint(out, ADAPTER, image_encoder="small_cnn", episodes=1,
                                  cameras=("base_camera",), image_size=64)


def test_camera_policy_runs_closed_loop_on_its_camera(camera_ckpt):
    policy = load_policy(camera_ckpt)
    assert policy.cameras == ["base_camera"] and policy.image_size == 64
    spy = _Recorder(policy)
    t = run_trials(lambda: spy, ADAPTER, plan_trials(["color"], 1, cfg=CFG), CFG, workers=1,
                   progress=False)
    assert t.height == 2 and (t["error"] == "").all() and (t["steps"] == 12).all()
    assert len(spy.seen) == 2 * 3  # 12 steps / 4 executed per chunk, two trials
    assert all(s == {"base_camera": (64, 64, 3)} for s in spy.seen)


def test_state_only_env_for_a_camera_policy_is_a_named_error(camera_ckpt):
    policy = load_policy(camera_ckpt)
    (spec,) = plan_trials(["color"], 1, cfg=CFG)[:1]
    env = make_env(spec.task)  # no cameras
    try:
        with pytest.raises(ValueError, match="base_camera"):
            run_trial(env, policy, ADAPTER, spec, CFG)
    finally:
        env.close()
