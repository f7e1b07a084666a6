"""Evaluation hooks: compare factor detectors with labels, measure scripted success.

For policy work: ``make_env(task, variant, seed)`` (from :mod:`finevla_policy.sim.envs`),
step it, keep a :class:`~finevla_policy.sim.detectors.SimLog` of the rollout (see
:func:`log_from_env_steps`) and score it with
:func:`~finevla_policy.sim.detectors.subgoals` / ``partial_credit``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from finevla_policy.sim.detectors import SimLog


def agreement(labels: dict[str, Any], detected: dict[str, Any]) -> dict[str, bool]:
    """Per factor: does the detector's reading match the scripted label?"""
    out = {"target_object": detected.get("lifted_object") == labels["target_object"],
           "active_arm": detected.get("active_arm") == labels["active_arm"],
           "grasp_attempts": detected.get("grasp_attempts") == labels["grasp_attempts"]}
    if "approach_direction" in labels:
        out["approach_direction"] = detected.get("approach_direction") == labels["approach_direction"]
    if "final_pose" in labels:
        out["final_pose"] = detected.get("final_pose") == labels["final_pose"]
    if "rotation_angle_deg" in labels:
        got = detected.get("rotation_angle_deg")
        out["rotation_angle_deg"] = got is not None and abs(got - labels["rotation_angle_deg"]) < 25
    return out


class StepLogger:
    """Collects a :class:`SimLog` while a policy steps an env (call after reset and each step)."""

    def __init__(self, env):
        self.u = env.unwrapped
        self.rows: dict[str, list] = {"tcp": [], "obj": [], "grasp": []}

    def __call__(self) -> None:
        u = self.u
        self.rows["tcp"].append([u.tcp_pose(a) for a in u.arm_names])
        self.rows["obj"].append([u.object_pose(o) for o in u.object_names])
        self.rows["grasp"].append(self.grasp_row())

    def grasp_row(self) -> list[list[bool]]:
        """arms x objects: is the arm grasping the object (ManiSkill's own test)."""
        u = self.u
        return [[u.is_grasping(a, o) for o in u.object_names] for a in u.arm_names]

    def log(self) -> SimLog:
        u = self.u
        return SimLog(arms=tuple(u.arm_names), objects=tuple(u.object_names),
                      tcp=np.asarray(self.rows["tcp"]), obj=np.asarray(self.rows["obj"]),
                      grasp=np.asarray(self.rows["grasp"], dtype=bool),
                      zones={z: u.zone_xy(z) for z in u.zone_names})


def success_rates(tasks: list[str] | None, episodes: int, seed: int = 0, *,
                  progress: bool = False, retry_rate: float = 0.15) -> dict[str, dict]:
    """State-only scripted demos per variant: success count and detector agreement."""
    from tqdm import tqdm

    from finevla_policy.sim.dataset import scene_seed
    from finevla_policy.sim.envs import make_env
    from finevla_policy.sim.facts import episode_labels
    from finevla_policy.sim.rollout import run_demo
    from finevla_policy.sim.scripted import sample_strategy
    from finevla_policy.sim.tasks import TASKS, get_task

    specs = [get_task(t) for t in tasks] if tasks else list(TASKS)
    out: dict[str, dict] = {}
    total = sum(len(t.variants) for t in specs) * episodes
    bar = tqdm(total=total, unit="demo", disable=not progress)
    for ti, task in enumerate(specs):
        env = make_env(task.env_id)
        for vi, var in enumerate(task.variants):
            ok = agree = 0
            for e in range(episodes):
                rng = np.random.default_rng((seed, ti, vi, e))
                st = sample_strategy(task, var, rng, retry_rate=retry_rate)
                demo = run_demo(env, var, scene_seed(seed, ti, e), strategy=st)
                ok += demo.success
                if demo.success:
                    agree += all(agreement(episode_labels(demo), demo.detected).values())
                bar.update()
            out[f"{task.env_id}/{var.name}"] = {"n": episodes, "success": ok,
                                                "rate": ok / episodes, "agree": agree}
        env.close()
    bar.close()
    return out
