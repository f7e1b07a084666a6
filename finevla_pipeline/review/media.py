"""Resolve an item's videos through LeRobot's metadata (LeRobot v3.0: several episodes per
mp4; ``meta/episodes`` gives each episode's file and its ``from``/``to`` timestamps).

The web app serves a video only as ``(item id, camera number)``; the file path comes from
the dataset's own metadata and is checked to lie inside the item's dataset directory.
"""

from __future__ import annotations

import functools
import threading
from dataclasses import dataclass
from pathlib import Path

from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

from finevla_pipeline.review.store import Item

_lock = threading.Lock()


@dataclass(frozen=True)
class VideoRef:
    key: str  # e.g. "observation.images.cam_high"
    path: Path  # absolute, inside the dataset dir
    from_s: float
    to_s: float


@functools.lru_cache(maxsize=32)
def _meta(dataset_dir: str) -> LeRobotDatasetMetadata:
    return LeRobotDatasetMetadata(repo_id=f"local/{Path(dataset_dir).name}", root=dataset_dir)


def metadata(dataset_dir: str) -> LeRobotDatasetMetadata:
    with _lock:
        return _meta(str(Path(dataset_dir).resolve()))


def item_videos(item: Item) -> list[VideoRef]:
    """The item's videos in camera order ([] if the dataset or its videos are missing)."""
    if not item.dataset_dir or not Path(item.dataset_dir).is_dir():
        return []
    root = Path(item.dataset_dir).resolve()
    meta = metadata(str(root))
    keys = [k for k in (item.cameras or meta.video_keys) if k in meta.video_keys]
    if meta.episodes is None or item.episode_index >= len(meta.episodes):
        return []
    ep = meta.episodes[item.episode_index]
    out = []
    for key in keys:
        path = (root / meta.get_video_file_path(item.episode_index, key)).resolve()
        if not path.is_relative_to(root) or not path.is_file():
            continue
        out.append(VideoRef(key, path, float(ep[f"videos/{key}/from_timestamp"]),
                            float(ep[f"videos/{key}/to_timestamp"])))
    return out
