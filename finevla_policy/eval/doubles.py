"""Test doubles of a steerable policy (named as such; never used as the real component).

They replay the suite's scripted demo controller: at the start of a trial
(``begin_episode``) the double runs the scripted program of some variant in its own env from
the trial's scene seed, keeps the demo's canonical action targets, and ``predict_chunk``
returns them chunk by chunk. Which variant it plays is what tells the doubles apart:

- :class:`ScriptedPolicyDouble` plays the variant whose FG instruction it was given (the
  first variant for the raw instruction): a perfectly steerable policy.
- :class:`InstructionBlindPolicyDouble` plays a variant chosen from the scene seed alone:
  it ignores language (S = 0 on every pair).
- :class:`AlwaysVariantBPolicyDouble` always plays the second variant of the task.
"""

from __future__ import annotations

import numpy as np

from finevla_policy.eval.protocol import TrialSpec
from finevla_policy.sim.tasks import TaskSpec, get_task

GRIP_OPEN_M = 0.04  # recorded finger target when open (canonical gripper 0 = open)


def demo_canonical_actions(demo) -> np.ndarray:
    """A scripted demo's action targets in canonical form: per arm (field-map order of the
    maniskill presets) TCP pose xyzw (w >= 0) and gripper closure in [0, 1]."""
    act = np.asarray(demo.action, dtype=np.float64)  # [T, A, 8]
    q = act[:, :, 3:7]
    q = np.where(q[:, :, 3:4] < 0, -q, q)
    grip = np.clip((GRIP_OPEN_M - act[:, :, 7:8]) / GRIP_OPEN_M, 0.0, 1.0)
    out = np.concatenate([act[:, :, :3], q, grip], axis=2)
    return out.reshape(out.shape[0], -1).astype(np.float32)


class _ReplayDouble:
    """Replays the scripted demo of ``choose(task, spec)``; subclasses pick the variant."""

    chunk_len = 16

    def __init__(self, state_dim: int = 29, action_dim: int = 8, chunk_len: int = 16):
        self.state_dim, self.action_dim, self.chunk_len = state_dim, action_dim, chunk_len
        self._envs: dict[str, object] = {}
        self._actions = np.zeros((1, action_dim), np.float32)
        self._cursor, self._k = 0, chunk_len
        self.config = {"head": type(self).__name__, "chunk_len": chunk_len}

    def choose(self, task: TaskSpec, spec: TrialSpec) -> str:
        raise NotImplementedError

    def begin_episode(self, spec: TrialSpec, exec_steps: int) -> None:
        from finevla_policy.sim.envs import make_env
        from finevla_policy.sim.rollout import run_demo
        from finevla_policy.sim.scripted import sample_strategy

        task = get_task(spec.task)
        env = self._envs.get(task.env_id) or make_env(task.env_id)
        self._envs[task.env_id] = env
        var = task.variant(self.choose(task, spec))
        st = sample_strategy(task, var, np.random.default_rng(spec.scene_seed), retry_rate=0.0)
        demo = run_demo(env, var, spec.scene_seed, strategy=st)
        self._actions = demo_canonical_actions(demo)
        self._cursor, self._k = 0, exec_steps

    def predict_chunk(self, state, instruction, guidance: float = 1.0, seed=None) -> np.ndarray:
        idx = np.minimum(np.arange(self._cursor, self._cursor + self.chunk_len),
                         len(self._actions) - 1)
        self._cursor += self._k
        return self._actions[idx]

    def close(self) -> None:
        for env in self._envs.values():
            env.close()
        self._envs.clear()


class ScriptedPolicyDouble(_ReplayDouble):
    """Test double: follows the FG instruction exactly (the suite's demo controller)."""

    def choose(self, task: TaskSpec, spec: TrialSpec) -> str:
        for v in task.variants:
            if v.fg_instruction == spec.instruction:
                return v.name
        return task.variants[0].name


class InstructionBlindPolicyDouble(_ReplayDouble):
    """Test double: ignores the instruction; the variant depends on the scene seed only."""

    def choose(self, task: TaskSpec, spec: TrialSpec) -> str:
        ids = [v for v in task.variants if not v.ood]
        return ids[spec.scene_seed % len(ids)].name


class AlwaysVariantBPolicyDouble(_ReplayDouble):
    """Test double: always executes the task's second variant."""

    def choose(self, task: TaskSpec, spec: TrialSpec) -> str:
        return task.variants[1].name
