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
    from finevla_policy.sim.envs import BIMANUAL_BASES, SINGLE_BASE, ArmEnv

    a = np.asarray(recorded_action, dtype=np.float64).reshape(len(u.arm_names), ACTION_PER_ARM)
    bimanual = isinstance(u, ArmEnv)
    out = {}
    for i, arm in enumerate(u.arm_names):
        base = np.array(BIMANUAL_BASES[arm] if bimanual else SINGLE_BASE)
        q = a[i, 3:7]
        norm = np.linalg.norm(q)
        q = q / norm if norm > 1e-8 else np.array([0.0, 0.0, 0.0, 1.0])
        eul = Rotation.from_quat(q).as_euler("XYZ")
        g = 1.0 if a[i, 7] > GRIP_HALF else -1.0
        out[arm] = np.concatenate([a[i, :3] - base, eul, [g]]).astype(np.float32)
    if bimanual:
        return {"panda-0": out["left"], "panda-1": out["right"]}
    return out["main"]
