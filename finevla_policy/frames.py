"""Content-hashed uint8 frame cache: a camera of a LeRobot v3.0 dataset decoded once.

``build_frame_cache(dataset_dir, video_key, size, cache_root)`` decodes every video file of
``video_key`` sequentially (PyAV), picks the frame nearest each dataset frame's timestamp
(episode ``from_timestamp`` + frame_index / fps), resizes to ``size`` x ``size`` and writes
``<cache_root>/<hash>.npy`` (uint8 [N, 3, size, size], channels first like the tensors
LeRobot hands a policy; row = the dataset's global ``index``).
The hash covers info.json, the episode metadata, the video files' sizes and mtimes, the key
and the size, so a changed dataset gets a new cache. Training memory-maps it and gathers
rows: it never decodes video.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import polars as pl

from finevla_policy.storage import atomic_path, content_hash


def _episodes(dataset_dir: Path) -> pl.DataFrame:
    files = sorted((dataset_dir / "meta" / "episodes").rglob("*.parquet"))
    if not files:
        raise FileNotFoundError(f"{dataset_dir / 'meta' / 'episodes'}: no episode metadata")
    return pl.concat([pl.read_parquet(f) for f in files], how="diagonal_relaxed")


def cache_key(dataset_dir: Path, video_key: str, size: int) -> str:
    info = (dataset_dir / "meta" / "info.json").read_text()
    videos = sorted((dataset_dir / "videos" / video_key).rglob("*.mp4"))
    stamp = [(str(v.relative_to(dataset_dir)), v.stat().st_size, v.stat().st_mtime_ns)
             for v in videos]
    eps = [(str(f), f.stat().st_size) for f in
           sorted((dataset_dir / "meta" / "episodes").rglob("*.parquet"))]
    return content_hash("finevla-frames/2", info, video_key, int(size), stamp, eps)


def decode_video(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """All frames (uint8 [N, H, W, 3]) and their presentation times in seconds."""
    import av

    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        frames, pts = [], []
        for frame in container.decode(stream):
            frames.append(frame.to_ndarray(format="rgb24"))
            pts.append(float(frame.pts * stream.time_base))
    if not frames:
        raise ValueError(f"{path}: no video frames")
    return np.stack(frames), np.asarray(pts)


def build_frame_cache(dataset_dir: Path | str, video_key: str, size: int,
                      cache_root: Path | str) -> Path:
    """The cache file for (dataset, camera, size); built only when missing."""
    dataset_dir = Path(dataset_dir)
    info = json.loads((dataset_dir / "meta" / "info.json").read_text())
    if video_key not in info.get("features", {}):
        raise KeyError(f"{dataset_dir / 'meta' / 'info.json'}: no feature {video_key!r}")
    out = Path(cache_root) / f"{cache_key(dataset_dir, video_key, size)}.npy"
    if out.is_file():
        return out
    eps = _episodes(dataset_dir).sort("episode_index")
    total = int(eps["length"].sum())
    arr = np.zeros((total, 3, size, size), np.uint8)
    fps = float(info["fps"])
    pattern = info["video_path"]
    col = f"videos/{video_key}"
    for (chunk, file), group in eps.group_by([f"{col}/chunk_index", f"{col}/file_index"]):
        path = dataset_dir / pattern.format(video_key=video_key, chunk_index=chunk,
                                            file_index=file)
        _fill(arr, path, group, col, fps, size)
    with atomic_path(out) as tmp, open(tmp, "wb") as f:
        np.save(f, arr)
    return out


def _fill(arr: np.ndarray, path: Path, group: pl.DataFrame, col: str, fps: float,
          size: int) -> None:
    import cv2

    frames, pts = decode_video(path)
    for row in group.iter_rows(named=True):
        start, n = int(row["dataset_from_index"]), int(row["length"])
        want = row[f"{col}/from_timestamp"] + np.arange(n) / fps
        idx = np.clip(np.searchsorted(pts, want - 0.5 / fps), 0, len(pts) - 1)
        for i, j in enumerate(idx):
            img = frames[j]
            if img.shape[0] != size or img.shape[1] != size:
                img = cv2.resize(img, (size, size), interpolation=cv2.INTER_AREA)
            arr[start + i] = img.transpose(2, 0, 1)


def open_frame_cache(path: Path | str) -> np.ndarray:
    """Memory-mapped uint8 [N, 3, size, size]."""
    return np.load(path, mmap_mode="r")


def camera_key(dataset_dir: Path | str, name: str) -> str:
    """The dataset feature of camera ``name``: itself when info.json declares it, else
    ``observation.images.<name>`` (so ``base_camera`` names the sim's camera)."""
    info_path = Path(dataset_dir) / "meta" / "info.json"
    features = json.loads(info_path.read_text()).get("features", {})
    for key in (name, f"observation.images.{name}"):
        if features.get(key, {}).get("dtype") == "video":
            return key
    videos = sorted(k for k, v in features.items() if v.get("dtype") == "video")
    raise KeyError(f"{info_path}: no video feature {name!r} (cameras: {videos})")


def episode_frame_rows(dataset_dir: Path | str) -> dict[int, tuple[int, int]]:
    """episode_index -> (first row of the frame cache, length)."""
    eps = _episodes(Path(dataset_dir))
    return {int(e): (int(a), int(n)) for e, a, n in
            eps.select("episode_index", "dataset_from_index", "length").iter_rows()}
