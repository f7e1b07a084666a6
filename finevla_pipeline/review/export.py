"""Export verified FG instructions into a LeRobot v3.0 copy of the source dataset.

LeRobot's own dataset tool (``lerobot.datasets.dataset_tools.add_features``) copies the
dataset (data, videos, metadata) and adds three per-frame string features next to the
original ``task``:

* ``fg_instruction``: the verified steps joined into one instruction ("" if unlabelled),
* ``fg_steps_json``: the steps as ``{"Step1": ..., ...}`` ("" if unlabelled),
* ``fg_provenance``: ``verified`` | ``propagated`` | "".

The copy loads with ``LeRobotDataset(repo_id, root=...)`` and trains with ``lerobot-train``
(extra string features ride along in the batch; ``task`` is untouched).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import polars as pl

from finevla_pipeline.storage import atomic_dir

FG_FEATURES = ("fg_instruction", "fg_steps_json", "fg_provenance")
_STRING = {"dtype": "string", "shape": (1,), "names": None}


def fg_text(steps: dict[str, str]) -> str:
    """``{"Step1": "Reach the cup", ...}`` -> ``"Reach the cup. Grasp its handle."``."""
    parts = []
    for text in steps.values():
        t = " ".join(str(text).split())
        if t:
            parts.append(t if t[-1] in ".!?" else t + ".")
    return " ".join(parts)


def frame_episode_indices(dataset_root: Path) -> np.ndarray:
    """episode_index of every frame, in the order add_features walks the data files."""
    files = sorted((dataset_root / "data").glob("*/*.parquet"))
    if not files:
        raise FileNotFoundError(f"{dataset_root}/data: no parquet files (not a LeRobot v3.0 "
                                "dataset?)")
    return np.concatenate([pl.read_parquet(f, columns=["episode_index"])["episode_index"]
                           .to_numpy() for f in files])


def export_fg(dataset_dir: Path, verified: pl.DataFrame, out_dir: Path,
              repo_id: str) -> dict[str, int]:
    """Write the FG copy to ``out_dir`` (must not exist). Returns counts for metadata."""
    from lerobot.datasets.dataset_tools import add_features
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    src = LeRobotDataset(repo_id=f"{repo_id}_source", root=dataset_dir)
    clash = [k for k in FG_FEATURES if k in src.meta.features]
    if clash:
        raise ValueError(f"{dataset_dir}: already has feature(s) {clash}")
    per_ep: dict[int, tuple[str, str, str]] = {}
    for r in verified.iter_rows(named=True):
        steps = json.loads(r["steps_json"])
        per_ep[int(r["episode_index"])] = (fg_text(steps), json.dumps(steps, ensure_ascii=False),
                                           str(r["provenance"]))
    ep_of_frame = frame_episode_indices(Path(dataset_dir))
    cols = {k: np.empty(len(ep_of_frame), dtype=object) for k in FG_FEATURES}
    for i, ep in enumerate(ep_of_frame.tolist()):
        vals = per_ep.get(ep, ("", "", ""))
        for k, v in zip(FG_FEATURES, vals, strict=True):
            cols[k][i] = v
    add_features(src, {k: (cols[k], dict(_STRING)) for k in FG_FEATURES},
                 output_dir=out_dir, repo_id=repo_id)
    labelled = sorted(e for e in per_ep if e in set(ep_of_frame.tolist()))
    return {"episodes": int(src.meta.total_episodes), "labelled_episodes": len(labelled),
            "frames": len(ep_of_frame),
            "labelled_frames": int(np.isin(ep_of_frame, labelled).sum())}


def export_fg_atomic(dataset_dir: Path, verified: pl.DataFrame, out_dir: Path,
                     repo_id: str) -> dict[str, int]:
    """:func:`export_fg` into a temporary sibling of ``out_dir``, swapped in on success: a
    failed export leaves the previous one intact, and an existing ``out_dir`` is replaced."""
    with atomic_dir(out_dir) as tmp:
        work = tmp / "dataset"
        counts = export_fg(dataset_dir, verified, work, repo_id)
        for entry in work.iterdir():
            os.replace(entry, tmp / entry.name)
        work.rmdir()
    return counts
