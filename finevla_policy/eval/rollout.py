"""One closed-loop trial: predict a chunk, execute its first k actions, repeat.

The episode is bounded (``EvalConfig.max_steps`` or the task's ``max_episode_steps``) and
stops early once the env has reported success ``settle_steps`` steps in a row. A policy may
define ``begin_episode(spec, exec_steps)`` (the scene-planning test doubles do); real
checkpoints do not need it.
"""

from __future__ import annotations

import time

import numpy as np

from finevla_policy.eval.protocol import EnvAdapter, EvalConfig, Policy, TrialResult, TrialSpec
from finevla_policy.eval.scoring import score_rollout
from finevla_policy.eval.sim_io import env_actions, observe
from finevla_policy.eval.steplog import EvalStepLogger
from finevla_policy.sim.tasks import get_task


def _bound(spec: TrialSpec, cfg: EvalConfig) -> int:
    task_max = get_task(spec.task).max_episode_steps
    return min(task_max, cfg.max_steps) if cfg.max_steps else task_max


def run_trial(env, policy: Policy, adapter: EnvAdapter, spec: TrialSpec, cfg: EvalConfig,
              frames: list | None = None, camera: str | None = None) -> TrialResult:
    """Run ``spec`` in ``env`` (made for ``spec.task``). With ``frames`` a list and ``camera``
    set (the env made with that camera), the camera image of every step is appended."""
    u = env.unwrapped
    task = get_task(spec.task)
    var = task.variant(spec.variant)
    u.variant = var
    # reconfigure: rebuild the physics scene, so nothing of the trial before (contact and
    # solver caches) reaches this one; without it a trial's outcome could depend on which
    # trial its worker ran before it (measured: 1 of 200 and 6 of 200 readings moved)
    obs, _ = env.reset(seed=spec.scene_seed, options={"reconfigure": True})
    k = cfg.exec_steps or getattr(policy, "exec_horizon", None) or policy.chunk_len
    if hasattr(policy, "begin_episode"):
        policy.begin_episode(spec, k)
    log = EvalStepLogger(env)
    log()
    limit, streak, once, ok = _bound(spec, cfg), 0, False, False
    t0, t_pol, steps = time.perf_counter(), 0.0, 0
    _grab(frames, camera, obs)
    while steps < limit:
        raw_state, env_state = observe(u)
        state = adapter.state_fn(raw_state, env_state)
        tp = time.perf_counter()
        chunk = np.asarray(policy.predict_chunk(state, spec.instruction, guidance=spec.guidance,
                                                seed=spec.scene_seed * 1000 + steps,
                                                **_camera_kwargs(policy, obs)))
        t_pol += time.perf_counter() - tp
        todo = chunk[: min(k, limit - steps)]
        for a in env_actions(u, np.stack([adapter.action_fn(a, state) for a in todo])):
            obs, _, _, _, info = env.step(a)
            steps += 1
            log()
            _grab(frames, camera, obs)
            ok = bool(info["success"][0])
            once = once or ok
            streak = streak + 1 if ok else 0
        if cfg.settle_steps and streak >= cfg.settle_steps:
            break
    seconds = time.perf_counter() - t0
    s = score_rollout(task.env_id, var, log.log())
    return TrialResult(spec=spec, steps=steps, seconds=seconds, success_end=ok,
                       success_once=once, subgoals=s.subgoals, credit=s.credit,
                       critical_done=s.critical_done, followed=s.followed, reading=s.reading,
                       policy_seconds=t_pol, env_seconds=seconds - t_pol)


def policy_cameras(policy: Policy) -> tuple[str, ...]:
    """The cameras a policy reads (``FinePolicy.cameras``); none for state-only policies and
    the test doubles."""
    return tuple(getattr(policy, "cameras", None) or ())


def _camera_kwargs(policy: Policy, obs) -> dict:
    """``images=`` for a policy with cameras: this step's image of each of its cameras (the env
    was made with them; ``predict_chunk`` resizes as the frame cache did in training)."""
    cams = policy_cameras(policy)
    if not cams:
        return {}
    sensors = obs.get("sensor_data", {}) if isinstance(obs, dict) else {}
    missing = [c for c in cams if c not in sensors]
    if missing:
        raise ValueError(f"the policy reads cameras {list(cams)} but the env's observation has "
                         f"no image of {missing}; make the env with cameras={list(cams)}")
    return {"images": {c: sensors[c]["rgb"][0].cpu().numpy().astype(np.uint8) for c in cams}}


def _grab(frames: list | None, camera: str | None, obs) -> None:
    if frames is None or camera is None:
        return
    frames.append(obs["sensor_data"][camera]["rgb"][0].cpu().numpy().astype(np.uint8))
