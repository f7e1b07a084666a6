"""Export verified FG instructions into a LeRobot v3.0 copy of the *whole* source dataset.

This is the per-source review export (asset ``fg_lerobot_dataset``, ``finevla review
export``). Training data comes from ``finevla mixtures export``
(:mod:`finevla_pipeline.mixtures.export`), which folds these modes in as mixtures:
``raw`` is the ``raw_only`` ratio and ``fg`` the ``fg_only`` ratio (``finevla mixtures
export --instruction raw|fg|both`` maps them), restricted to the episodes a policy may
train on (quality gate passed, held-out variants and the bench split left out). The texts
come from :mod:`finevla_pipeline.mixtures.text`.

LeRobot's own dataset tool (``lerobot.datasets.dataset_tools.add_features``) copies the
dataset (data, videos, metadata) and adds three per-frame string features next to the
original ``task``:

* ``fg_instruction``: the verified steps joined into one instruction ("" if unlabelled),
* ``fg_steps_json``: the steps as ``{"Step1": ..., ...}`` ("" if unlabelled),
* ``fg_provenance``: ``verified`` | ``propagated`` | "".

``instruction`` chooses what the dataset's own ``task`` (the language a policy such as SmolVLA
or pi0 is conditioned on by ``lerobot-train``) holds afterwards, per labelled episode:

* ``raw`` (default): the original task, untouched;
* ``fg``: the FG instruction;
* ``both``: ``"<original task>: <FG instruction>"``.

Unlabelled episodes keep their original task in every mode. With ``fg`` or ``both`` the
original task is kept per frame in a fourth string feature, ``raw_task``. The tasks are
rewritten with LeRobot's own ``dataset_tools.modify_tasks`` (``meta/tasks.parquet``, the
``task_index`` column, the episodes' ``tasks``, ``total_tasks``).

The copy loads with ``LeRobotDataset(repo_id, root=...)`` and trains with ``lerobot-train``
(string features ride along in the batch as lists of str, like ``task``; a policy's
features are only the ``observation.*`` / ``action*`` keys (``dataset_to_policy_features``), so
normalisation never sees them: keep these names outside those prefixes.
tests/e2e/test_lerobot_train_export.py runs ``lerobot-train`` on an export).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import polars as pl

from finevla_pipeline.mixtures.text import INSTRUCTION_MODES, fg_text, task_text
from finevla_pipeline.storage import atomic_dir

__all__ = ["FG_FEATURES", "INSTRUCTION_MODES", "RAW_TASK", "export_fg", "export_fg_atomic",
           "fg_text", "frame_episode_indices", "task_text"]

FG_FEATURES = ("fg_instruction", "fg_steps_json", "fg_provenance")
RAW_TASK = "raw_task"
_STRING = {"dtype": "string", "shape": (1,), "names": None}


def _data_column(dataset_root: Path, column: str) -> np.ndarray:
    files = sorted((dataset_root / "data").glob("*/*.parquet"))
    if not files:
        raise FileNotFoundError(f"{dataset_root}/data: no parquet files (not a LeRobot v3.0 "
                                "dataset?)")
    return np.concatenate([pl.read_parquet(f, columns=[column])[column].to_numpy()
                           for f in files])


def frame_episode_indices(dataset_root: Path) -> np.ndarray:
    """episode_index of every frame, in the order add_features walks the data files."""
    return _data_column(dataset_root, "episode_index")


def export_fg(dataset_dir: Path, verified: pl.DataFrame, out_dir: Path,
              repo_id: str, instruction: str = "raw") -> dict[str, int]:
    """Write the FG copy to ``out_dir`` (must not exist). Returns counts for metadata."""
    from lerobot.datasets.dataset_tools import add_features, modify_tasks
    from lerobot.datasets.io_utils import load_episodes
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    if instruction not in INSTRUCTION_MODES:
        raise ValueError(f"instruction must be one of {INSTRUCTION_MODES}, got {instruction!r}")
    src = LeRobotDataset(repo_id=f"{repo_id}_source", root=dataset_dir)
    names = FG_FEATURES + ((RAW_TASK,) if instruction != "raw" else ())
    clash = [k for k in names if k in src.meta.features]
    if clash:
        raise ValueError(f"{dataset_dir}: already has feature(s) {clash}")
    per_ep: dict[int, tuple[str, str, str]] = {}
    for r in verified.iter_rows(named=True):
        steps = json.loads(r["steps_json"])
        per_ep[int(r["episode_index"])] = (fg_text(steps), json.dumps(steps, ensure_ascii=False),
                                           str(r["provenance"]))
    ep_of_frame = frame_episode_indices(Path(dataset_dir))
    frame_eps = set(ep_of_frame.tolist())
    cols = {k: np.empty(len(ep_of_frame), dtype=object) for k in FG_FEATURES}
    for i, ep in enumerate(ep_of_frame.tolist()):
        vals = per_ep.get(ep, ("", "", ""))
        for k, v in zip(FG_FEATURES, vals, strict=True):
            cols[k][i] = v
    episode_tasks: dict[int, str] = {}
    if instruction != "raw":
        task_names = list(src.meta.tasks.index)
        cols[RAW_TASK] = np.array([task_names[int(t)] for t in
                                   _data_column(Path(dataset_dir), "task_index")], dtype=object)
        episodes = src.meta.episodes if src.meta.episodes is not None else \
            load_episodes(src.root)
        for ep in sorted(frame_eps):
            tasks = list(episodes[ep]["tasks"])
            if len(tasks) > 1:  # modify_tasks keeps one task per episode: refuse, lose nothing
                raise ValueError(f"{dataset_dir}: episode {ep} has {len(tasks)} tasks; "
                                 f"instruction={instruction!r} needs one task per episode "
                                 "(export with instruction='raw')")
            fg = per_ep.get(ep, ("",))[0]
            if fg:  # modify_tasks keeps the original task of every other episode
                episode_tasks[ep] = task_text(tasks[0] if tasks else "", fg, instruction)
    add_features(src, {k: (cols[k], dict(_STRING)) for k in names},
                 output_dir=out_dir, repo_id=repo_id)
    if episode_tasks:
        modify_tasks(LeRobotDataset(repo_id=repo_id, root=out_dir), episode_tasks=episode_tasks)
    labelled = sorted(e for e in per_ep if e in frame_eps)
    return {"episodes": int(src.meta.total_episodes), "labelled_episodes": len(labelled),
            "frames": len(ep_of_frame),
            "labelled_frames": int(np.isin(ep_of_frame, labelled).sum())}


def export_fg_atomic(dataset_dir: Path, verified: pl.DataFrame, out_dir: Path,
                     repo_id: str, instruction: str = "raw") -> dict[str, int]:
    """:func:`export_fg` into a temporary sibling of ``out_dir``, swapped in on success: a
    failed export leaves the previous one intact, and an existing ``out_dir`` is replaced."""
    with atomic_dir(out_dir) as tmp:
        work = tmp / "dataset"
        counts = export_fg(dataset_dir, verified, work, repo_id, instruction)
        for entry in work.iterdir():
            os.replace(entry, tmp / entry.name)
        work.rmdir()
    return counts
