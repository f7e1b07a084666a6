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
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

from finevla_policy.sim.facts import episode_labels, step_records
from finevla_policy.sim.rollout import Demo
from finevla_policy.sim.tasks import CONTROL_FREQ
from finevla_policy.storage import episode_id, write_parquet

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


def ground_truth_path(dataset_dir: Path) -> Path:
    return Path(dataset_dir) / GROUND_TRUTH_FILE


def read_ground_truth(dataset_dir: Path) -> pl.DataFrame:
    """The raw table (one row per episode); :func:`load_ground_truth` gives typed records."""
    path = ground_truth_path(dataset_dir)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no ground-truth table (not a generated sim dataset?)")
    df = pl.read_parquet(path)
    if "episode_index" not in df.columns:
        raise ValueError(f"{path}: needs an episode_index column, has {df.columns}")
    return df


@dataclass(frozen=True)
class GTStepRecord:
    """One scripted step: name, arm, frames ``[start, end)`` and its SPEC §5 facts."""

    name: str
    arm: str
    start: int
    end: int
    facts: dict[str, Any]


@dataclass(frozen=True)
class EpisodeTruth:
    """One episode's row of ``ground_truth.parquet``, typed. Columns an older or hand-made
    table lacks are None (or empty), never guessed."""

    episode_index: int
    episode_id: str | None
    source: str | None
    task: str | None
    task_name: str | None
    variant: str | None
    factor: str | None
    retry: bool | None
    success: bool | None
    fps: float
    arms: tuple[str, ...]
    objects: tuple[str, ...]
    zones: tuple[str, ...]
    steps: tuple[GTStepRecord, ...]
    labels: dict[str, Any]
    detected: dict[str, Any]
    fg_instruction: str | None
    object_starts: dict[str, tuple[float, float, float]]  # scene object -> start x, y, z

    @property
    def target(self) -> str | None:
        """The object the variant names (``red_cube``), from the labels."""
        t = self.labels.get("target_object")
        return str(t) if t else None

    @property
    def lifted_object(self) -> str | None:
        """The object the sim's detector saw lifted (sim state, not the variant's label)."""
        t = self.detected.get("lifted_object")
        return str(t) if isinstance(t, str) and t else None


def _json_cell(path: Path, idx: int, name: str, value: Any, default: Any) -> Any:
    if value is None or value == "":
        return default
    if not isinstance(value, str):
        return value
    try:
        return json.loads(value)
    except json.JSONDecodeError as err:
        raise ValueError(f"{path}: episode {idx}: column {name!r} is not JSON: {err}") from err


def _steps(path: Path, idx: int, raw: Any) -> tuple[GTStepRecord, ...]:
    recs = _json_cell(path, idx, "steps", raw, [])
    out = []
    for s in recs if isinstance(recs, list) else []:
        if isinstance(s, dict) and "start" in s and "end" in s:
            out.append(GTStepRecord(str(s.get("name", "")), str(s.get("arm", "main")),
                                    int(s["start"]), int(s["end"]), dict(s.get("facts") or {})))
    return tuple(out)


def _json_object(path: Path, idx: int, name: str, value: Any) -> dict[str, Any]:
    """A JSON-object column (``scene``, ``labels``, ``detected``); empty or null -> {}."""
    out = _json_cell(path, idx, name, value, {}) or {}
    if not isinstance(out, dict):  # bad data in the file, not a caller's type error
        msg = f"{path}: episode {idx}: column {name!r} is not a JSON object: {str(value)[:80]!r}"
        raise ValueError(msg)  # noqa: TRY004
    return out


def _object_starts(path: Path, idx: int, scene: dict[str, Any]
                   ) -> dict[str, tuple[float, float, float]]:
    out = {}
    for name, pose in (scene.get("objects") or {}).items():
        try:
            out[str(name)] = (float(pose[0]), float(pose[1]), float(pose[2]))
        except (TypeError, ValueError, IndexError, KeyError):
            raise ValueError(f"{path}: episode {idx}: scene object {name!r} has no start "
                             f"position [x, y, z, ...]: {str(pose)[:80]!r}") from None
    return out


def episode_truth(row: dict[str, Any], path: Path = Path(GROUND_TRUTH_FILE)) -> EpisodeTruth:
    """A typed record from one row (a dict) of the ground-truth table."""
    idx = int(row["episode_index"])
    scene = _json_object(path, idx, "scene", row.get("scene"))
    objs = row.get("objects") or list((scene.get("objects") or {}).keys())
    opt = row.get
    return EpisodeTruth(
        episode_index=idx, episode_id=opt("episode_id"), source=opt("source"),
        task=opt("task"), task_name=opt("task_name"), variant=opt("variant"),
        factor=opt("factor"),
        retry=None if opt("retry") is None else bool(opt("retry")),
        success=None if opt("success") is None else bool(opt("success")),
        fps=float(opt("fps") or CONTROL_FREQ), arms=tuple(opt("arms") or ()),
        objects=tuple(str(o) for o in objs), zones=tuple(str(z) for z in scene.get("zones") or {}),
        steps=_steps(path, idx, opt("steps")),
        labels=_json_object(path, idx, "labels", opt("labels")),
        detected=_json_object(path, idx, "detected", opt("detected")),
        fg_instruction=opt("fg_instruction"), object_starts=_object_starts(path, idx, scene))


def load_ground_truth(dataset_dir: Path) -> dict[int, EpisodeTruth]:
    """episode_index -> :class:`EpisodeTruth` for every row of the dataset's ground truth."""
    df = read_ground_truth(dataset_dir)
    path = ground_truth_path(dataset_dir)
    return {t.episode_index: t for t in (episode_truth(r, path) for r in df.iter_rows(named=True))}


def load_tcp_tracks(dataset_dir: Path) -> dict[int, dict[str, np.ndarray]]:
    """episode_index -> {arm: TCP pose per frame ``(T, 7)``: x, y, z, qx, qy, qz, qw}, read
    from the recorded ``observation.state`` (the layout of :func:`features`); arms are
    ``main`` for one arm, ``left``/``right`` for two. {} when the dataset has no frames."""
    files = sorted((Path(dataset_dir) / "data").rglob("*.parquet"))
    if not files:
        return {}
    df = pl.concat([pl.read_parquet(f, columns=["episode_index", "frame_index",
                                                "observation.state"]) for f in files])
    df = df.sort("episode_index", "frame_index")
    width = len(df["observation.state"][0])
    arms = ["main"] if width == STATE_PER_ARM else ["left", "right"]
    out: dict[int, dict[str, np.ndarray]] = {}
    for (idx,), g in df.group_by(["episode_index"], maintain_order=True):
        state = np.asarray(g["observation.state"].to_list(), dtype=np.float64)
        out[int(idx)] = {a: state[:, k * STATE_PER_ARM + 7: k * STATE_PER_ARM + 14]
                         for k, a in enumerate(arms)}
    return out
