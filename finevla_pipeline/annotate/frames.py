"""Frames for the VLM: 4 fps sampling, view roles, LeRobot decoding, contact sheets.

- :func:`sample_timestamps`: episode-relative times at 4 fps, snapped to the source frame
  grid; at most 1024 time points for one view, 512 for several views (one image per view
  per time point); a longer episode is sampled uniformly at the cap (lower effective fps).
- :func:`view_roles`: the main view (``main_camera`` of the source, else the first non-wrist
  camera) decides steps; wrist cameras (key names with wrist/hand/gripper/eye_in_hand) and
  any other views only refine detail.
- :class:`EpisodeVideos` finds an episode's video file and time span in a LeRobot dataset:
  v3.0 (several episodes per file; ``videos/<key>/from_timestamp`` in ``meta/episodes``) or
  v2.1 (one file per episode). Frames are decoded with
  ``lerobot.datasets.video_utils.decode_video_frames``.
- :func:`contact_sheets`: tiles in a grid with the source timestamp drawn on each tile.
"""

from __future__ import annotations

import json
import math
import re
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import cv2
import numpy as np
import polars as pl

TARGET_FPS = 4.0
CAP_SINGLE = 1024
CAP_MULTI = 512
_WRIST = re.compile(r"wrist|hand|gripper|eye_in_hand|in_hand", re.IGNORECASE)
Role = Literal["main", "wrist", "side"]
# LeRobot's torchcodec path shares one cached VideoDecoder per video file across threads,
# and a v3.0 file holds many episodes: two drafting threads decoding the same file at once
# crash the process (SIGSEGV). Decoding is serialized; the VLM requests stay concurrent.
_DECODE_LOCK = threading.Lock()


def sample_timestamps(n_frames: int, fps: float, n_views: int = 1, target_fps: float = TARGET_FPS,
                      cap: int | None = None) -> np.ndarray:
    """Episode-relative timestamps (s) on the source grid ``k / fps``, ``k < n_frames``."""
    if n_frames <= 0:
        return np.zeros(0)
    cap = cap if cap is not None else (CAP_SINGLE if n_views <= 1 else CAP_MULTI)
    if fps <= target_fps:
        idx = np.arange(n_frames)
    else:
        n = math.floor((n_frames - 1) / fps * target_fps + 1e-9) + 1
        idx = np.round(np.arange(n) * fps / target_fps).astype(int)
    if len(idx) > cap:  # too long: uniform over the episode at the cap
        idx = np.round(np.linspace(0, n_frames - 1, cap)).astype(int)
    return np.unique(np.clip(idx, 0, n_frames - 1)) / fps


def view_roles(keys: list[str], main_camera: str | None = None) -> dict[str, Role]:
    if not keys:
        return {}
    if main_camera is not None and main_camera not in keys:
        raise ValueError(f"main_camera {main_camera!r} is not a video key; known: {keys}")
    main = main_camera or next((k for k in keys if not _WRIST.search(k)), keys[0])
    return {k: "main" if k == main else ("wrist" if _WRIST.search(k) else "side") for k in keys}


@dataclass(frozen=True)
class ViewFrames:
    """One camera's frames: ``images`` is ``UInt8[np.ndarray, "N H W 3"]`` (RGB)."""

    key: str
    role: Role
    timestamps: np.ndarray  # Float["N"], episode-relative seconds
    images: np.ndarray

    @property
    def label(self) -> str:
        short = self.key.removeprefix("observation.images.")
        return f"{self.role.upper()} view ({short})"


@dataclass(frozen=True)
class FrameSet:
    episode_id: str
    views: tuple[ViewFrames, ...]  # main first
    fps: float  # effective sampling rate

    @property
    def main(self) -> ViewFrames:
        return self.views[0]

    @property
    def n_time_points(self) -> int:
        return len(self.views[0].timestamps) if self.views else 0


@dataclass(frozen=True)
class VideoSpan:
    path: Path
    from_s: float
    to_s: float | None


class EpisodeVideos:
    """Locates episode videos in a LeRobot v2.1 or v3.0 dataset directory."""

    def __init__(self, dataset_dir: str | Path):
        self.root = Path(dataset_dir)
        info_path = self.root / "meta" / "info.json"
        if not info_path.is_file():
            raise FileNotFoundError(f"{info_path}: not a LeRobot dataset (no meta/info.json)")
        self.info = json.loads(info_path.read_text())
        self.version = str(self.info.get("codebase_version", ""))
        self.fps = float(self.info["fps"])
        self.keys = [k for k, f in self.info["features"].items() if f.get("dtype") == "video"]
        self._episodes: pl.DataFrame | None = None

    def _episodes_v3(self) -> pl.DataFrame:
        if self._episodes is None:
            files = sorted((self.root / "meta" / "episodes").glob("*/*.parquet"))
            if not files:
                raise FileNotFoundError(f"{self.root}/meta/episodes: no episode metadata files")
            self._episodes = pl.concat([pl.read_parquet(f) for f in files], how="diagonal_relaxed")
        return self._episodes

    def span(self, episode_index: int, key: str) -> VideoSpan:
        if key not in self.keys:
            raise KeyError(f"{self.root}: no video key {key!r}; known: {self.keys}")
        tmpl = self.info["video_path"]
        if self.version.startswith("v2"):
            chunk = episode_index // int(self.info.get("chunks_size", 1000))
            rel = tmpl.format(episode_chunk=chunk, video_key=key, episode_index=episode_index)
            return VideoSpan(self.root / rel, 0.0, None)
        eps = self._episodes_v3().filter(pl.col("episode_index") == episode_index)
        if eps.height != 1:
            raise KeyError(f"{self.root}: episode {episode_index} not in meta/episodes")
        row = eps.row(0, named=True)
        rel = tmpl.format(video_key=key, chunk_index=int(row[f"videos/{key}/chunk_index"]),
                          file_index=int(row[f"videos/{key}/file_index"]))
        return VideoSpan(self.root / rel, float(row[f"videos/{key}/from_timestamp"]),
                         float(row[f"videos/{key}/to_timestamp"]))

    def decode(self, episode_index: int, key: str, timestamps: np.ndarray,
               backend: str | None = None) -> np.ndarray:
        """``UInt8["N H W 3"]`` frames at episode-relative ``timestamps``."""
        from lerobot.datasets.video_utils import decode_video_frames

        sp = self.span(episode_index, key)
        if not sp.path.is_file():
            raise FileNotFoundError(f"{sp.path}: video of episode {episode_index} ({key}) missing")
        query = [round(sp.from_s + float(t), 6) for t in timestamps]
        if sp.to_s is not None:
            query = [min(q, sp.to_s - 0.5 / self.fps) for q in query]
        with _DECODE_LOCK:
            frames = decode_video_frames(sp.path, query, tolerance_s=0.5 / self.fps + 1e-3,
                                         backend=backend, return_uint8=True)
        return frames.permute(0, 2, 3, 1).contiguous().numpy()


def resize_long_side(img: np.ndarray, max_side: int) -> np.ndarray:
    h, w = img.shape[:2]
    s = max_side / max(h, w)
    if s >= 1:
        return img
    size = (max(1, round(w * s)), max(1, round(h * s)))
    return cv2.resize(img, size, interpolation=cv2.INTER_AREA)


def load_frames(videos: EpisodeVideos, episode_id: str, episode_index: int, n_frames: int,
                main_camera: str | None = None, keys: list[str] | None = None,
                max_side: int = 448, backend: str | None = None) -> FrameSet:
    """Sample and decode every view of one episode (main view first)."""
    keys = keys or videos.keys
    roles = view_roles(keys, main_camera)
    order = sorted(keys, key=lambda k: ("main", "side", "wrist").index(roles[k]))
    ts = sample_timestamps(n_frames, videos.fps, n_views=len(keys))
    views = []
    for k in order:
        imgs = videos.decode(episode_index, k, ts, backend)
        imgs = np.stack([resize_long_side(im, max_side) for im in imgs])
        views.append(ViewFrames(k, roles[k], ts, imgs))
    eff = (len(ts) - 1) / max(float(ts[-1] - ts[0]), 1e-9) if len(ts) > 1 else TARGET_FPS
    return FrameSet(episode_id, tuple(views), round(min(eff, TARGET_FPS), 3))


def draw_timestamp(img: np.ndarray, t: float) -> np.ndarray:
    """The source time (s) in a black box at the top-left, scaled to the tile."""
    out = np.ascontiguousarray(img.copy())
    h = out.shape[0]
    scale = max(0.35, h / 240)
    thick = max(1, round(scale * 1.5))
    label = f"{t:.2f}s"
    (tw, th), base = cv2.getTextSize(label, cv2.FONT_HERSHEY_SIMPLEX, scale, thick)
    pad = max(2, round(3 * scale))
    cv2.rectangle(out, (0, 0), (tw + 2 * pad, th + base + 2 * pad), (0, 0, 0), -1)
    cv2.putText(out, label, (pad, pad + th), cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255),
                thick, cv2.LINE_AA)
    return out


@dataclass(frozen=True)
class Sheet:
    image: np.ndarray  # UInt8["H W 3"]
    t0: float
    t1: float
    n_tiles: int


def contact_sheets(view: ViewFrames, columns: int = 4, per_sheet: int = 16,
                   tile_width: int = 256) -> list[Sheet]:
    """Grids of ``per_sheet`` timestamped tiles (row-major, in time order)."""
    tiles = []
    for t, im in zip(view.timestamps, view.images, strict=True):
        h, w = im.shape[:2]
        tile = cv2.resize(im, (tile_width, max(1, round(h * tile_width / w))),
                          interpolation=cv2.INTER_AREA)
        tiles.append((float(t), draw_timestamp(tile, float(t))))
    sheets = []
    for s in range(0, len(tiles), per_sheet):
        chunk = tiles[s:s + per_sheet]
        th, tw = chunk[0][1].shape[:2]
        rows = math.ceil(len(chunk) / columns)
        grid = np.zeros((rows * th, min(columns, len(chunk)) * tw, 3), np.uint8)
        for i, (_, tile) in enumerate(chunk):
            r, c = divmod(i, columns)
            grid[r * th:(r + 1) * th, c * tw:(c + 1) * tw] = tile[:th, :tw]
        sheets.append(Sheet(grid, chunk[0][0], chunk[-1][0], len(chunk)))
    return sheets


def to_jpeg(img: np.ndarray, quality: int = 85) -> bytes:
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(img, cv2.COLOR_RGB2BGR),
                           [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return buf.tobytes()
