"""Frame sampling, view roles, LeRobot decoding (v3.0 multi-episode files), contact sheets."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from annotate_synth import tiny_frameset

from finevla_pipeline.annotate.frames import (
    CAP_MULTI,
    CAP_SINGLE,
    EpisodeVideos,
    ViewFrames,
    contact_sheets,
    draw_timestamp,
    load_frames,
    sample_timestamps,
    to_jpeg,
    view_roles,
)
from finevla_pipeline.annotate.hybrid import frame_parts


def test_sampling_at_4fps_on_the_source_grid():
    ts = sample_timestamps(n_frames=301, fps=30.0)  # 10 s
    assert len(ts) == 41 and ts[0] == 0 and ts[-1] == pytest.approx(10.0)
    np.testing.assert_allclose(np.diff(ts), 0.25, atol=1 / 30)
    assert np.allclose(ts * 30, np.round(ts * 30))  # on source frames


def test_sampling_caps_single_and_multi_view():
    n = 30 * 60 * 10  # 10 minutes at 30 fps
    single = sample_timestamps(n, 30.0, n_views=1)
    multi = sample_timestamps(n, 30.0, n_views=3)
    assert len(single) == CAP_SINGLE and len(multi) == CAP_MULTI
    assert single[0] == 0 and single[-1] == pytest.approx((n - 1) / 30)
    assert len(sample_timestamps(10, 2.0)) == 10  # slower than 4 fps: every frame


def test_view_roles():
    keys = ["observation.images.wrist_left", "observation.images.top",
            "observation.images.wrist_right"]
    assert view_roles(keys) == {keys[0]: "wrist", keys[1]: "main", keys[2]: "wrist"}
    assert view_roles(keys, main_camera=keys[2])[keys[2]] == "main"
    with pytest.raises(ValueError, match="not a video key"):
        view_roles(keys, main_camera="observation.images.nope")


def test_contact_sheet_tiles_carry_timestamps():
    fs = tiny_frameset(n=6)
    sheets = contact_sheets(fs.main, columns=4, per_sheet=4, tile_width=64)
    assert [s.n_tiles for s in sheets] == [4, 2]
    assert (sheets[0].t0, sheets[0].t1, sheets[1].t0) == (0.0, 0.75, 1.0)
    assert sheets[0].image.shape == (64, 256, 3) and sheets[1].image.shape == (64, 128, 3)
    tile = sheets[0].image[:, :64]
    assert tile[2:12, 2:30].max() >= 200  # white text in the top-left badge
    assert np.array_equal(draw_timestamp(np.zeros((64, 64, 3), np.uint8), 1.5)[40:],
                          np.zeros((24, 64, 3), np.uint8))
    jpg = to_jpeg(sheets[0].image)
    assert cv2.imdecode(np.frombuffer(jpg, np.uint8), cv2.IMREAD_COLOR).shape == (64, 256, 3)


def test_frame_parts_label_views_and_times():
    fs = tiny_frameset(n=3, views=("observation.images.cam_high", "observation.images.hand"))
    parts = frame_parts(fs)
    assert [p.caption for p in parts][:2] == ["MAIN view (cam_high) t=0.00s",
                                              "MAIN view (cam_high) t=0.25s"]
    assert parts[-1].caption == "WRIST view (hand) t=0.50s"
    sheet_parts = frame_parts(fs, sheets=True)
    assert len(sheet_parts) == 2 and "contact sheet 0.00s-0.50s" in sheet_parts[0].caption


@pytest.fixture(scope="module")
def v30_dataset(tmp_path_factory):
    from finevla_pipeline.sources.synthetic import SyntheticSpec, write_dataset

    root = tmp_path_factory.mktemp("v30") / "ds"
    return write_dataset(root, SyntheticSpec(n_episodes=2, length=45, fps=15, video=True,
                                             image_size=32))


def test_decode_v30_episode_inside_a_shared_file(v30_dataset):
    vids = EpisodeVideos(v30_dataset)
    key = vids.keys[0]
    s0, s1 = vids.span(0, key), vids.span(1, key)
    assert s0.path == s1.path and s1.from_s == pytest.approx(3.0, abs=0.1)  # same file
    fs = load_frames(vids, "synth/1", 1, 45)
    v = fs.main
    assert isinstance(v, ViewFrames) and v.role == "main" and len(v.timestamps) == 12
    # the synthetic video's blue channel encodes the frame index: 60 + 120 i / (n - 1)
    blue = v.images[:, :, :, 2].mean(axis=(1, 2))
    want = 60 + 120 * np.round(v.timestamps * 15) / 44
    np.testing.assert_allclose(blue, want, atol=6)


def test_missing_dataset_names_the_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="meta/info.json"):
        EpisodeVideos(tmp_path)
