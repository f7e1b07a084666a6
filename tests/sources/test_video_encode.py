"""``FrameEncoder`` (the converter's video encoder thread) against LeRobot's own encoder.

The same episodes are written twice with ``write_dataset``: with LeRobot 0.6.1's streaming
encoder and with ours. The videos must decode to the same frames, ``info.json`` must describe
the same video streams, ``LeRobotDataset`` must read ours unchanged, and the image statistics
must agree (``Uint8Stats``: exact sums instead of float32 running means)."""

from __future__ import annotations

import json
from pathlib import Path

import av
import numpy as np
import pytest
from lerobot.configs.video import RGBEncoderConfig
from lerobot.datasets.compute_stats import RunningQuantileStats

from finevla_pipeline.sources.robot_bags import frame_image
from finevla_pipeline.sources.video_encode import FrameEncoder, Uint8Stats
from finevla_pipeline.sources.writer import Episode, Layout, write_dataset

H, W, CAM = 240, 320, "observation.images.wrist"  # >= 300 px wide: LeRobot downsamples


def _episodes() -> list[Episode]:
    eps = []
    for e, n in enumerate((24, 17)):
        t = np.linspace(0, 1, n)[:, None]
        state = np.hstack([np.sin(t + e), np.cos(t)]).astype(np.float32)
        eps.append(Episode(origin=f"ep{e}", task="pick", state=state, action=state + 0.1,
                           images={"wrist": [frame_image(k, (H, W), e) for k in range(n)]}))
    return eps


def _layout(ep: Episode) -> Layout:
    return Layout(fps=30, state_dim=2, action_dim=2, cameras={"wrist": (H, W)})


def _frames(root: Path) -> list[np.ndarray]:
    out = []
    for mp4 in sorted((root / "videos").rglob("*.mp4")):
        with av.open(str(mp4)) as c:
            out += [f.to_ndarray(format="rgb24") for f in c.decode(video=0)]
    return out


@pytest.fixture(scope="module")
def both(tmp_path_factory) -> tuple[Path, Path]:
    tmp = tmp_path_factory.mktemp("video_encode")
    eps = _episodes()
    theirs = write_dataset(tmp / "lerobot", eps, _layout, "t/lerobot", "x", "t",
                           lerobot_encoder=True)
    ours = write_dataset(tmp / "ours", eps, _layout, "t/ours", "x", "t")
    return theirs, ours


def test_our_videos_decode_to_the_same_frames_as_lerobots(both):
    theirs, ours = both
    a, b = _frames(theirs), _frames(ours)
    assert len(a) == len(b) == 24 + 17
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    fa = json.loads((theirs / "meta" / "info.json").read_text())["features"][CAM]
    fb = json.loads((ours / "meta" / "info.json").read_text())["features"][CAM]
    assert fa == fb and fb["info"]["video.codec"] == "h264"
    assert fb["info"]["video.pix_fmt"] == "yuv420p"


def test_lerobot_reads_our_dataset_unchanged(both):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    _, ours = both
    ds = LeRobotDataset("t/ours", root=ours)
    assert (ds.num_episodes, ds.num_frames) == (2, 41)
    item = ds[24 + 5]  # episode 1, frame 5
    img = (item[CAM].permute(1, 2, 0).numpy() * 255).round()
    want = _frames(ours)[24 + 5].astype(np.float64)
    assert np.abs(img - want).max() <= 1.0
    assert int(item["episode_index"]) == 1 and int(item["frame_index"]) == 5


def test_image_statistics_agree_with_lerobots(both):
    theirs, ours = both
    sa = json.loads((theirs / "meta" / "stats.json").read_text())[CAM]
    sb = json.loads((ours / "meta" / "stats.json").read_text())[CAM]
    assert sa.keys() == sb.keys()
    for key in ("min", "max", "count"):
        assert sa[key] == sb[key], key
    for key in ("mean", "std"):
        np.testing.assert_allclose(sb[key], sa[key], rtol=1e-3, err_msg=key)
    for key in (k for k in sa if k.startswith("q")):  # one 5000th of the range: < 1/255
        np.testing.assert_allclose(sb[key], sa[key], atol=1 / 255, err_msg=key)


def test_uint8_stats_are_exact_and_match_lerobot_when_the_range_is_fixed():
    rng = np.random.default_rng(3)
    frames = [rng.integers(0, 256, (500, 3), dtype=np.uint8) for _ in range(30)]
    frames[0][:2] = [[0, 0, 0], [255, 255, 255]]  # the whole range in the first frame
    ours, theirs = Uint8Stats(), RunningQuantileStats()
    for f in frames:
        ours.update(f)
        theirs.update(f)
    a, b = ours.get_statistics(), theirs.get_statistics()
    allx = np.concatenate(frames).astype(np.float64)
    np.testing.assert_allclose(a["mean"], allx.mean(0), rtol=1e-7)
    np.testing.assert_allclose(a["std"], allx.std(0), rtol=1e-5)
    for key in ("min", "max", "count", "q01", "q10", "q50", "q90", "q99"):
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    np.testing.assert_allclose(a["std"], b["std"], rtol=1e-4)


def test_a_full_queue_waits_instead_of_dropping_frames(tmp_path):
    enc = FrameEncoder(fps=10, rgb_encoder=RGBEncoderConfig(vcodec="h264", preset="ultrafast",
                                                            g=2), queue_maxsize=1)
    enc.start_episode(["cam"], tmp_path)
    for k in range(40):
        enc.feed_frame("cam", frame_image(k, (32, 48), 0))
    path, stats = enc.finish_episode()["cam"]
    with av.open(str(path)) as c:
        assert sum(1 for _ in c.decode(video=0)) == 40
    assert stats is not None and int(stats["count"][0]) == 40 * 32 * 48


def test_an_encoder_failure_is_raised_naming_the_camera(tmp_path):
    enc = FrameEncoder(fps=10, rgb_encoder=RGBEncoderConfig(vcodec="h264", preset="ultrafast",
                                                            g=2), queue_maxsize=1)
    enc.start_episode(["cam"], tmp_path)
    enc.feed_frame("cam", frame_image(0, (32, 48), 0))
    bad = np.zeros((32, 48, 4), np.uint8)  # four channels: not an RGB frame
    with pytest.raises(RuntimeError, match="Encoder thread for cam"):
        for _ in range(50):
            enc.feed_frame("cam", bad)
        enc.finish_episode()
