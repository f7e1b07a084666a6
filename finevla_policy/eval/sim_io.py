"""The suite's recorded layout, read from a live env and written back as controller actions.

Same layout as the recorded datasets (docs/sim.md "Recorded layout"): per arm
``observation.state`` = 7 joints, TCP ``[x y z qx qy qz qw]`` (world, xyzw, w >= 0), mean
finger joint (0.04 open .. 0 closed); ``action`` per arm = TCP target pose (world, xyzw) and
finger target; ``observation.environment_state`` = ``MAX_OBJECTS`` object poses.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

MAX_OBJECTS = 2  # object slots of observation.environment_state (as recorded)
STATE_PER_ARM = 15
ACTION_PER_ARM = 8
GRIP_HALF = 0.02  # finger target above this (m) = open


def observe(u) -> tuple[np.ndarray, np.ndarray]:
    """(observation.state, observation.environment_state) of the unwrapped env ``u``."""
    agents = u.arm_agents()
    parts = []
    for arm in u.arm_names:
        q = agents[arm].robot.get_qpos()[0].cpu().numpy().astype(np.float64)
        parts += [q[:7], u.tcp_pose(arm), [float(q[7:9].mean())]]
    env = np.zeros((MAX_OBJECTS, 7))
    env[:, 6] = 1.0
    for k, name in enumerate(u.object_names[:MAX_OBJECTS]):
        env[k] = u.object_pose(name)
    return np.concatenate(parts).astype(np.float32), env.reshape(-1).astype(np.float32)


def env_action(u, recorded_action: np.ndarray):
    """A recorded action (per arm TCP target world xyzw + finger target) -> the
    ``pd_ee_pose`` controller's action (position relative to the arm base, XYZ Euler,
    gripper +1 open / -1 closed)."""
    return env_actions(u, np.asarray(recorded_action)[None])[0]


def env_actions(u, recorded: np.ndarray) -> list:
    """:func:`env_action` of every row of ``recorded`` [k, Da_raw] (one rotation conversion
    for the whole chunk)."""
    from finevla_policy.sim.envs import BIMANUAL_BASES, SINGLE_BASE, ArmEnv

    arms = len(u.arm_names)
    a = np.asarray(recorded, dtype=np.float64).reshape(len(recorded), arms, ACTION_PER_ARM)
    bimanual = isinstance(u, ArmEnv)
    q = a[:, :, 3:7].reshape(-1, 4)
    norm = np.linalg.norm(q, axis=1, keepdims=True)
    q = np.where(norm > 1e-8, q / np.maximum(norm, 1e-300), [0.0, 0.0, 0.0, 1.0])
    eul = Rotation.from_quat(q).as_euler("XYZ").reshape(len(a), arms, 3)
    grip = np.where(a[:, :, 7:8] > GRIP_HALF, 1.0, -1.0)
    bases = np.array([BIMANUAL_BASES[arm] if bimanual else SINGLE_BASE for arm in u.arm_names])
    out = np.concatenate([a[:, :, :3] - bases, eul, grip], axis=2).astype(np.float32)
    if bimanual:
        return [{"panda-0": row[0], "panda-1": row[1]} for row in out]
    return [row[0] for row in out]
