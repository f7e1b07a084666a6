"""Write demos as a LeRobot v3.0 dataset plus the ground-truth side table.

Layout of ``observation.state`` per arm (15 values): 7 joint angles (rad), TCP pose
``[x, y, z, qx, qy, qz, qw]`` (world frame, unit quaternion xyzw, w >= 0), gripper (mean
finger joint, 0.04 m open .. 0 closed). ``action`` per arm (8 values): TCP target pose (same
layout) and finger target (0.04 open, 0 closed): the absolute target for the next frame.
Two-arm datasets concatenate left then right. ``observation.environment_state`` holds
``MAX_OBJECTS`` object poses (7 each, world frame, xyzw), zero position and identity
rotation in unused slots; the slot names are in the ground truth's ``objects`` column.
The presets ``maniskill_panda_eef`` and ``maniskill_two_panda_eef`` describe exactly this.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

from finevla_policy.storage import episode_id, write_parquet
from finevla_policy.sim.facts import episode_labels, step_records
from finevla_policy.sim.rollout import Demo
from finevla_policy.sim.tasks import CONTROL_FREQ

MAX_OBJECTS = 2
STATE_PER_ARM = 15
ACTION_PER_ARM = 8
GROUND_TRUTH_FILE = "ground_truth.parquet"
_JOINTS = [f"joint_{i}" for i in range(1, 8)]
_POSE = ["x", "y", "z", "qx", "qy", "qz", "qw"]


def _arm_prefixes(bimanual: bool) -> list[str]:
    return ["left_", "right_"] if bimanual else [""]


def features(bimanual: bool, cameras: list[str], image_size: int) -> dict[str, dict]:
    pre = _arm_prefixes(bimanual)
    state_names = [p + n for p in pre for n in _JOINTS + ["tcp_" + c for c in _POSE] + ["gripper"]]
    action_names = [p + n for p in pre for n in ["tcp_" + c for c in _POSE] + ["gripper"]]
    env_names = [f"object_{k}.{c}" for k in range(MAX_OBJECTS) for c in _POSE]
    feats: dict[str, dict] = {
        "observation.state": {"dtype": "float32", "shape": (len(state_names),),
                              "names": state_names},
        "action": {"dtype": "float32", "shape": (len(action_names),), "names": action_names},
        "observation.environment_state": {"dtype": "float32", "shape": (len(env_names),),
                                          "names": env_names},
    }
    for cam in cameras:
        feats[f"observation.images.{cam}"] = {
            "dtype": "video", "shape": (image_size, image_size, 3),
            "names": ["height", "width", "channels"]}
    return feats


def demo_arrays(demo: Demo) -> dict[str, np.ndarray]:
    """The per-frame vectors written for ``demo`` (float32)."""
    T = demo.length
    state = np.concatenate([np.concatenate([demo.qpos[:, a], demo.tcp[:, a],
                                            demo.gripper[:, a, None]], axis=1)
                            for a in range(len(demo.arms))], axis=1)
    action = np.concatenate([demo.action[:, a] for a in range(len(demo.arms))], axis=1)
    env = np.zeros((T, MAX_OBJECTS, 7))
    env[:, :, 6] = 1.0
    n = min(MAX_OBJECTS, len(demo.object_names))
    env[:, :n] = demo.objects[:, :n]
    return {"observation.state": state.astype(np.float32),
            "action": action.astype(np.float32),
            "observation.environment_state": env.reshape(T, -1).astype(np.float32)}


def add_demo(ds, demo: Demo, cameras: list[str]) -> None:
    arrs = demo_arrays(demo)
    for t in range(demo.length):
        frame: dict[str, Any] = {k: v[t] for k, v in arrs.items()}
        for cam in cameras:
            frame[f"observation.images.{cam}"] = demo.images[cam][t]
        frame["task"] = demo.task.raw_instruction
        ds.add_frame(frame)
    ds.save_episode()


def ground_truth_row(demo: Demo, source: str, episode_index: int) -> dict[str, Any]:
    steps = step_records(demo)
    return {
        "episode_id": episode_id(source, episode_index),
        "episode_index": episode_index,
        "source": source,
        "task": demo.task.env_id,
        "task_name": demo.task.name,
        "variant": demo.variant.name,
        "factor": demo.variant.factor,
        "ood": demo.variant.ood,
        "seed": demo.seed,
        "raw_instruction": demo.task.raw_instruction,
        "fg_instruction": demo.variant.fg_instruction,
        "success": bool(demo.success),
        "length": demo.length,
        "fps": CONTROL_FREQ,
        "arms": list(demo.arms),
        "objects": list(demo.object_names[:MAX_OBJECTS]),
        "strategy": json.dumps(demo.strategy.to_dict(), sort_keys=True),
        "path_shape": demo.strategy.path,
        "retry": bool(demo.strategy.retry),
        "step_names": [s["name"] for s in steps],
        "step_starts": [s["start"] for s in steps],
        "step_ends": [s["end"] for s in steps],
        "steps": json.dumps(steps, sort_keys=True),
        "labels": json.dumps(episode_labels(demo), sort_keys=True),
        "detected": json.dumps(demo.detected, sort_keys=True, default=float),
        "scene": json.dumps(demo.scene, sort_keys=True),
    }


def write_ground_truth(rows: list[dict[str, Any]], dataset_dir: Path) -> Path:
    df = pl.DataFrame(rows).sort("episode_index")
    return write_parquet(df, Path(dataset_dir) / GROUND_TRUTH_FILE)


def read_ground_truth(dataset_dir: Path) -> pl.DataFrame:
    path = Path(dataset_dir) / GROUND_TRUTH_FILE
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no ground-truth table (not a generated sim dataset?)")
    return pl.read_parquet(path)
