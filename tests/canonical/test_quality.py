# ruff: noqa: F811  -- pytest fixtures imported from ingest_helpers
"""Video gate (SPEC §2, video part) and mean_sq_jerk."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from ingest_helpers import copy_ds, g1_converted, synthetic_video_ds  # noqa: F401 -- fixtures

from finevla_pipeline.canonical.quality import (
    VideoReader,
    check_episode_video,
    count_segment_frames,
    mean_sq_jerk,
    sample_times,
)
from finevla_pipeline.config import Thresholds
from finevla_pipeline.sources.lerobot import open_dataset

TH = Thresholds(min_seconds=1.0)


def _gate(ds_dir: Path, ep: int, th: Thresholds = TH, length: int | None = None):
    ds = open_dataset(ds_dir)
    row = ds.episode(ep)
    segs = [(ds.video_file(ep, k), row[f"videos/{k}/from_timestamp"],
             row[f"videos/{k}/to_timestamp"]) for k in ds.video_keys]
    reader = VideoReader()
    try:
        return check_episode_video(reader, segs, length or row["length"], ds.fps, th)
    finally:
        reader.close()


def test_sample_times_inside_segment() -> None:
    ts = sample_times(3.0, 4.5, 4.0, 30.0)
    assert ts[0] == 3.0 and ts[-1] < 4.5 and len(ts) == 6
    assert np.allclose(np.diff(ts), 0.25, atol=1 / 30)
    assert sample_times(1.0, 1.01, 4.0, 30.0) == [1.0]


def test_count_segment_frames() -> None:
    pts = np.arange(90) / 30
    assert count_segment_frames(pts, 0.0, 1.5, 30) == 45
    assert count_segment_frames(pts, 1.5, 3.0, 30) == 45


def test_good_and_black_episodes(synthetic_video_ds: Path) -> None:
    ok = _gate(synthetic_video_ds, 0)
    assert ok.ok and ok.status == "ok" and ok.black_fraction == 0.0 and ok.video_frames == 45
    black = _gate(synthetic_video_ds, 1)
    assert black.status == "black_segment" and black.black_fraction == 1.0
    assert "file-000.mp4" in black.reason and "black_segment: 100%" in black.reason
    assert _gate(synthetic_video_ds, 2).ok  # the episode after the black one, same mp4


def test_black_fraction_threshold(synthetic_video_ds: Path) -> None:
    lenient = Thresholds(min_seconds=1.0, black_fraction=1.0)
    assert _gate(synthetic_video_ds, 1, lenient).ok
    strict_level = Thresholds(min_seconds=1.0, black_level=255.0)
    assert _gate(synthetic_video_ds, 0, strict_level).status == "black_segment"


def test_too_short(synthetic_video_ds: Path) -> None:
    v = _gate(synthetic_video_ds, 0, Thresholds(min_seconds=2.0))
    assert v.status == "too_short" and "1.50 s < 2.0 s" in v.reason


def test_frame_count_mismatch(synthetic_video_ds: Path) -> None:
    v = _gate(synthetic_video_ds, 0, length=50)
    assert v.status == "frame_mismatch" and "45 frames" in v.reason and "table has 50" in v.reason


def test_missing_video(synthetic_video_ds: Path, tmp_path: Path) -> None:
    ds = copy_ds(synthetic_video_ds, tmp_path / "ds")
    mp4 = next((ds / "videos").rglob("*.mp4"))
    mp4.unlink()
    v = _gate(ds, 0)
    assert v.status == "video_missing" and str(mp4) in v.reason


def test_unreadable_video(synthetic_video_ds: Path, tmp_path: Path) -> None:
    ds = copy_ds(synthetic_video_ds, tmp_path / "ds")
    mp4 = next((ds / "videos").rglob("*.mp4"))
    mp4.write_bytes(b"\x00" * 2048)
    v = _gate(ds, 0)
    assert v.status == "video_unreadable" and str(mp4) in v.reason


def test_no_cameras() -> None:
    v = check_episode_video(VideoReader(), [], 60, 30.0, TH)
    assert v.ok and v.status == "none" and v.black_fraction is None


def test_real_g1_videos_pass(g1_converted: Path) -> None:
    for ep in (0, 11):
        v = _gate(g1_converted, ep)
        assert v.ok, v.reason
        assert v.video_frames == open_dataset(g1_converted).episode(ep)["length"]


def test_mean_sq_jerk_properties() -> None:
    t = np.linspace(0, 1, 200)
    line = {"a": np.stack([t, 2 * t], 1)}
    assert mean_sq_jerk(line) == pytest.approx(0.0, abs=1e-12)
    smooth = {"a": np.sin(2 * np.pi * t)[:, None]}
    scaled = {"a": 5.0 * np.sin(2 * np.pi * t)[:, None] + 3.0}
    assert mean_sq_jerk(smooth) == pytest.approx(mean_sq_jerk(scaled), rel=1e-9)
    # resampled (same motion, more frames) gives about the same figure
    t2 = np.linspace(0, 1, 400)
    assert mean_sq_jerk({"a": np.sin(2 * np.pi * t2)[:, None]}) == pytest.approx(
        mean_sq_jerk(smooth), rel=0.05)
    noisy = {"a": smooth["a"] + np.random.default_rng(0).normal(0, 0.01, smooth["a"].shape)}
    assert mean_sq_jerk(noisy) > 100 * mean_sq_jerk(smooth)
    assert mean_sq_jerk({"a": np.zeros((3, 2))}) is None
    assert mean_sq_jerk({"a": np.ones((50, 2))}) is None
    assert mean_sq_jerk({}) is None
