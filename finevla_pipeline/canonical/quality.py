"""Quality gate, video part (SPEC §2), and the smoothness figure ``mean_sq_jerk``.

An episode is rejected when, for any camera, its video is

- ``video_missing``: the mp4 named by the episode metadata does not exist;
- ``video_unreadable``: the file cannot be opened or the sampled frames cannot be decoded;
- ``too_short``: the episode (``length / fps``) or its video segment is shorter than
  ``thresholds.min_seconds``;
- ``black_segment``: more than ``thresholds.black_fraction`` of the frames sampled at
  ``thresholds.video_sample_fps`` have a mean intensity below ``thresholds.black_level``
  (0-255);
- ``frame_mismatch``: the number of video frames in the episode's segment
  ``[from_timestamp, to_timestamp)`` differs from the episode's row count in the table;
- ``fps_mismatch``: the video's own frame rate (median step of its packet times) differs
  from ``meta/info.json``'s fps by more than :data:`FPS_TOLERANCE`.

LeRobot v3.0 stores several episodes per mp4; each episode's segment comes from
``meta/episodes``. Frames are counted by demuxing packets (no decoding) with PyAV and
sampled frames are decoded through LeRobot's own decoders (torchcodec, or PyAV where
torchcodec cannot load).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from finevla_pipeline.config import Thresholds

VIDEO_CODES = ("video_missing", "video_unreadable", "too_short", "black_segment",
               "frame_mismatch", "fps_mismatch")
FPS_TOLERANCE = 0.02  # relative difference allowed between the video's rate and info.json's


@dataclass(frozen=True)
class VideoCheck:
    """Verdict of the video gate for one episode (all cameras)."""

    status: str  # ok | none (no cameras) | one of VIDEO_CODES
    reason: str | None = None
    black_fraction: float | None = None
    video_frames: int | None = None  # frames in the segment (smallest over cameras)

    @property
    def ok(self) -> bool:
        return self.reason is None


@dataclass
class VideoReader:
    """Per-run caches: packet times per file and LeRobot's decoder cache."""

    backend: str | None = None
    _pts: dict[str, np.ndarray] = field(default_factory=dict)
    _decoders: object | None = None

    def __post_init__(self) -> None:
        if self.backend is None:
            from lerobot.utils.import_utils import get_safe_default_video_backend

            self.backend = get_safe_default_video_backend()

    def packet_times(self, path: Path) -> np.ndarray:
        """Sorted presentation times (s) of every video packet of ``path``."""
        key = str(path)
        if key not in self._pts:
            import av

            with av.open(key) as container:
                stream = container.streams.video[0]
                tb = float(stream.time_base)
                pts = [p.pts * tb for p in container.demux(stream) if p.pts is not None]
            self._pts[key] = np.sort(np.asarray(pts, dtype=np.float64))
        return self._pts[key]

    def frames(self, path: Path, timestamps: list[float], tolerance_s: float) -> np.ndarray:
        """Decoded RGB frames ``uint8 (N, 3, H, W)`` at the given timestamps."""
        from lerobot.datasets import video_utils as vu

        if self.backend == "torchcodec":
            if self._decoders is None:
                self._decoders = vu.VideoDecoderCache()
            out = vu.decode_video_frames_torchcodec(path, timestamps, tolerance_s,
                                                    decoder_cache=self._decoders,
                                                    return_uint8=True)
        else:
            out = vu.decode_video_frames_pyav(path, timestamps, tolerance_s, return_uint8=True)
        return out.numpy()

    def close(self) -> None:
        if self._decoders is not None:
            self._decoders.clear()  # type: ignore[attr-defined]
        self._pts.clear()


def sample_times(from_ts: float, to_ts: float, sample_fps: float, fps: float) -> list[float]:
    """Timestamps at ``sample_fps`` inside ``[from_ts, to_ts)``, on the video's frame grid."""
    last = to_ts - 1.0 / fps
    n = max(1, math.floor((last - from_ts) * sample_fps) + 1)
    ts = from_ts + np.arange(n) / sample_fps
    ts = np.round(ts * fps) / fps  # snap to frame times
    return [float(t) for t in np.unique(np.clip(ts, from_ts, max(last, from_ts)))]


def video_fps(pts: np.ndarray) -> float | None:
    """The video's own frame rate: 1 / the median step of its packet times."""
    if len(pts) < 2:
        return None
    step = float(np.median(np.diff(pts)))
    return 1.0 / step if step > 0 else None


def count_segment_frames(pts: np.ndarray, from_ts: float, to_ts: float, fps: float) -> int:
    half = 0.5 / fps
    return int(np.searchsorted(pts, to_ts - half) - np.searchsorted(pts, from_ts - half))


def check_segment(reader: VideoReader, path: Path, from_ts: float, to_ts: float, length: int,
                  fps: float, th: Thresholds) -> VideoCheck:
    """The gate for one camera's segment of one episode."""
    if not path.is_file():
        return VideoCheck("video_missing", f"video_missing: {path} not found")
    try:
        pts = reader.packet_times(path)
    except Exception as err:  # noqa: BLE001 -- any demux error means unreadable; named below
        return VideoCheck("video_unreadable", f"video_unreadable: {path}: {err}")
    own = video_fps(pts)
    if own is not None and abs(own / fps - 1.0) > FPS_TOLERANCE:
        return VideoCheck("fps_mismatch", f"fps_mismatch: {path} runs at {own:.3g} fps, but "
                          f"meta/info.json says fps {fps:g}")
    n = count_segment_frames(pts, from_ts, to_ts, fps)
    seconds = to_ts - from_ts
    if seconds < th.min_seconds:
        return VideoCheck("too_short", f"too_short: video segment {seconds:.2f} s < "
                          f"{th.min_seconds} s ({path})", video_frames=n)
    if n != length:
        return VideoCheck("frame_mismatch", f"frame_mismatch: {path} has {n} frames in "
                          f"[{from_ts:.3f}, {to_ts:.3f}) s, the table has {length}",
                          video_frames=n)
    try:
        frames = reader.frames(path, sample_times(from_ts, to_ts, th.video_sample_fps, fps),
                               tolerance_s=0.5 / fps)
    except Exception as err:  # noqa: BLE001 -- decoder errors vary by backend; named below
        return VideoCheck("video_unreadable", f"video_unreadable: {path}: cannot decode "
                          f"frames: {str(err).splitlines()[0]}", video_frames=n)
    means = frames.reshape(len(frames), -1).mean(axis=1)
    black = float(np.mean(means < th.black_level))
    if black > th.black_fraction:
        return VideoCheck("black_segment", f"black_segment: {black:.0%} of sampled frames "
                          f"darker than {th.black_level}/255 (limit {th.black_fraction:.0%}) "
                          f"in {path}", black_fraction=black, video_frames=n)
    return VideoCheck("ok", None, black_fraction=black, video_frames=n)


def check_episode_video(reader: VideoReader, segments: list[tuple[Path, float, float]],
                        length: int, fps: float, th: Thresholds) -> VideoCheck:
    """The gate over all cameras of one episode (``segments``: path, from_ts, to_ts).

    The first failing camera decides; ``black_fraction`` is the largest over cameras.
    """
    seconds = length / fps
    if seconds < th.min_seconds:
        return VideoCheck("too_short", f"too_short: {length} frames at {fps:g} fps = "
                          f"{seconds:.2f} s < {th.min_seconds} s")
    if not segments:
        return VideoCheck("none")
    checks = [check_segment(reader, p, a, b, length, fps, th) for p, a, b in segments]
    fractions = [c.black_fraction for c in checks if c.black_fraction is not None]
    frames = [c.video_frames for c in checks if c.video_frames is not None]
    bad = next((c for c in checks if not c.ok), None)
    base = bad or checks[0]
    return VideoCheck(base.status, base.reason, max(fractions) if fractions else None,
                      min(frames) if frames else None)


def mean_sq_jerk(action: dict[str, np.ndarray]) -> float | None:
    """Normalised mean squared jerk of canonical actions (lower = smoother).

    Each dimension is scaled to [0, 1] by its range over the episode (constant dimensions
    are skipped) and time to [0, 1] by the episode length, so the figure has no units and
    does not depend on fps or amplitude: ``mean_d mean_t (Δ³ â_d · T³)²``. ``None`` for
    episodes shorter than 4 frames or without moving dimensions.
    """
    cols = [np.asarray(a, np.float64).reshape(len(a), -1) for a in action.values()]
    if not cols:
        return None
    x = np.concatenate(cols, axis=1)
    t = x.shape[0]
    if t < 4:
        return None
    rng = x.max(axis=0) - x.min(axis=0)
    moving = rng > 1e-9
    if not moving.any():
        return None
    xn = (x[:, moving] - x[:, moving].min(axis=0)) / rng[moving]
    jerk = np.diff(xn, n=3, axis=0) * float(t - 1) ** 3
    return float(np.mean(jerk**2))
