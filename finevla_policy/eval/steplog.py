"""The evaluation's sim log: the same :class:`~finevla_policy.sim.detectors.SimLog` as
:class:`finevla_policy.sim.evaluate.StepLogger`, for a fraction of its cost per step.

``StepLogger`` asks ``env.is_grasping(arm, obj)`` per pair: ManiSkill's Panda test builds
two 4x4 torch matrices from the finger poses and normalises torch vectors of one row, about
4.5 ms per pair on a loaded core, i.e. more than a third of an ``env.step`` for two cubes.
:func:`grasp_matrix` runs the same test (the contact impulses of both fingers with the
object divided by the physics time step, force >= ``min_force`` N and the angle to the
finger's opening direction <= ``max_angle`` deg, both fingers) in float32 numpy, with the
contact list read once per step. It applies to agents whose ``is_grasping`` is the Panda's;
any other agent goes through ``env.is_grasping``. ``tests/eval/test_steplog.py`` pins the
log equal to ``StepLogger``'s on scripted rollouts that grasp.
"""

from __future__ import annotations

import numpy as np

from finevla_policy.sim.evaluate import StepLogger

MIN_FORCE = 0.5  # N, ManiSkill's Panda.is_grasping defaults
MAX_ANGLE_DEG = 85.0


def _opening_axis(raw_pose: np.ndarray) -> np.ndarray:
    """Column 1 (the y axis) of the rotation of a (p, q wxyz) pose, float32 as ManiSkill."""
    r, i, j, k = raw_pose[3:7].astype(np.float32)
    two_s = np.float32(2.0) / np.float32(r * r + i * i + j * j + k * k)
    return np.array([two_s * (i * j - k * r), 1 - two_s * (i * i + k * k),
                     two_s * (j * k + i * r)], np.float32)


def _unit(x: np.ndarray, eps: float = 1e-6) -> np.ndarray:
    n = np.float32(np.linalg.norm(x))
    return x * (np.float32(1.0) / (n if n >= eps else np.float32(1.0)))


def _angle_ok(force: np.ndarray, direction: np.ndarray) -> bool:
    dot = np.clip(np.dot(_unit(direction), _unit(force)), -1.0, 1.0)
    return bool(np.rad2deg(np.arccos(np.float32(dot))) <= MAX_ANGLE_DEG)


def _is_panda(agent) -> bool:
    from mani_skill.agents.robots.panda.panda import Panda

    return type(agent).is_grasping is Panda.is_grasping


def grasp_matrix(u) -> np.ndarray:
    """Bool [arms, objects]: the sim's grasp test of every arm and object of env ``u``
    (unwrapped), False before the first step (as ``FineVLAEnv.is_grasping``)."""
    out = np.zeros((len(u.arm_names), len(u.object_names)), bool)
    if int(u.elapsed_steps[0]) == 0:
        return out
    contacts = u.scene.px.get_contacts()
    dt = np.float32(u.scene.px.timestep)
    agents = u.arm_agents()
    for a, arm in enumerate(u.arm_names):
        if _is_panda(agents[arm]):
            out[a] = _panda_grasps(u, agents[arm], contacts, dt)
        else:
            out[a] = [u.is_grasping(arm, o) for o in u.object_names]
    return out


def _panda_grasps(u, agent, contacts, dt: np.float32) -> list[bool]:
    """Panda.is_grasping of every object: both fingers' contact force >= MIN_FORCE and
    within MAX_ANGLE_DEG of the finger's opening direction (read only when forces pass)."""
    from mani_skill.utils import sapien_utils

    fingers = (agent.finger1_link, agent.finger2_link)
    dirs: list[np.ndarray] | None = None
    out = []
    for name in u.object_names:
        ent = u.objects[name]._bodies[0].entity
        forces = [np.asarray(sapien_utils.get_pairwise_contact_impulse(
            contacts, f._bodies[0].entity, ent), np.float32) / dt for f in fingers]
        if not all(np.linalg.norm(f) >= MIN_FORCE for f in forces):
            out.append(False)
            continue
        if dirs is None:
            axes = [_opening_axis(f.pose.raw_pose[0].cpu().numpy()) for f in fingers]
            dirs = [axes[0], -axes[1]]
        out.append(all(_angle_ok(f, d) for f, d in zip(forces, dirs, strict=True)))
    return out


class EvalStepLogger(StepLogger):
    """``StepLogger`` with the grasp test from :func:`grasp_matrix` (numpy, the same answers
    as ManiSkill's per-pair ``is_grasping``)."""

    def grasp_row(self):
        return grasp_matrix(self.u)
