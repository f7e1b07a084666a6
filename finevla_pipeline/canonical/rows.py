"""Per-episode consistency of the raw rows, checked before canonicalization.

LeRobot's data files are trusted for nothing the pipeline can check itself:

- ``row_count``: the data file holds as many rows for the episode as ``meta/episodes``
  says it is long (a repeated ``episode_index`` merges two episodes' rows into one);
- ``frame_order``: ``frame_index`` is ``0, 1, ..., length-1`` and the timestamps are
  strictly increasing (after sorting by ``frame_index``);
- ``fps_mismatch``: the timestamps' median step agrees with ``meta/info.json``'s fps
  within :data:`FPS_TOLERANCE` (a wrong fps silently rescales every duration).

Each problem rejects the episode with ``<code>: <detail>``; the video's own frame rate is
checked by the video gate (:mod:`finevla_pipeline.canonical.quality`).
"""

from __future__ import annotations

import numpy as np

ROW_CODES = ("row_count", "frame_order", "fps_mismatch")
FPS_TOLERANCE = 0.02  # relative


def _first_bad(ok: np.ndarray) -> int:
    return int(np.flatnonzero(~ok)[0])


def frame_order_problem(frame_index: np.ndarray | None, timestamps: np.ndarray | None
                        ) -> str | None:
    if frame_index is not None and len(frame_index):
        fi = np.asarray(frame_index, np.int64)
        expected = np.arange(len(fi))
        if not np.array_equal(fi, expected):
            at = _first_bad(fi == expected)
            return (f"frame_order: frame_index must be 0..{len(fi) - 1} in order; row {at} "
                    f"has {int(fi[at])} (repeated or missing frame indices)")
    if timestamps is not None and len(timestamps) > 1:
        step = np.diff(np.asarray(timestamps, np.float64))
        if not (step > 0).all():
            at = _first_bad(step > 0) + 1
            return (f"frame_order: timestamps must increase strictly; frame {at} has "
                    f"{float(timestamps[at]):.4f} s after {float(timestamps[at - 1]):.4f} s")
    return None


def fps_problem(timestamps: np.ndarray | None, fps: float, where: str) -> str | None:
    if timestamps is None or len(timestamps) < 2 or fps <= 0:
        return None
    step = float(np.median(np.diff(np.asarray(timestamps, np.float64))))
    if step <= 0 or abs(step * fps - 1.0) > FPS_TOLERANCE:
        seen = f"{1.0 / step:.3g} fps" if step > 0 else "no progress"
        return (f"fps_mismatch: {where} says fps {fps:g}, but the timestamps step "
                f"{step:.4f} s ({seen})")
    return None


def rows_problem(vectors: dict[str, np.ndarray], length: int, fps: float, where: str
                 ) -> str | None:
    """The first consistency problem of one episode's raw rows, or None."""
    sizes = {k: len(v) for k, v in vectors.items()}
    n = max(sizes.values(), default=0)
    if n != length:
        return (f"row_count: the data file has {n} rows for this episode, but meta/episodes "
                f"says length {length} (a repeated or wrong episode_index?)")
    return (frame_order_problem(vectors.get("frame_index"), vectors.get("timestamp"))
            or fps_problem(vectors.get("timestamp"), fps, where))
