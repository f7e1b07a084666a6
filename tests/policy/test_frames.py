"""The uint8 frame cache holds exactly what LeRobot decodes, and is keyed by content."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from finevla_policy.frames import build_frame_cache, open_frame_cache

KEY = "observation.images.cam"


@pytest.fixture(scope="module")
def video_dataset(tmp_path_factory):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = tmp_path_factory.mktemp("vid") / "ds"
    features = {"observation.state": {"dtype": "float32", "shape": (2,), "names": None},
                "action": {"dtype": "float32", "shape": (2,), "names": None},
                KEY: {"dtype": "video", "shape": (32, 32, 3),
                      "names": ["height", "width", "channels"]}}
    ds = LeRobotDataset.create("finevla/frames_test", fps=10, root=root, features=features,
                               use_videos=True)
    rng = np.random.default_rng(0)
    for ep in range(2):
        for i in range(6 + 3 * ep):
            img = np.zeros((32, 32, 3), np.uint8)
            img[:, : 4 * (i + 1)] = 60 * (ep + 1)  # a bar that grows: frames differ
            img[..., 2] = rng.integers(0, 40)
            ds.add_frame({"observation.state": np.zeros(2, np.float32),
                          "action": np.zeros(2, np.float32), KEY: img, "task": "move"})
        ds.save_episode()
    ds.finalize()
    return root


def test_cache_equals_lerobot_decode(video_dataset, tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    path = build_frame_cache(video_dataset, KEY, 32, tmp_path)
    cache = open_frame_cache(path)
    ds = LeRobotDataset("finevla/frames_test", root=video_dataset)
    assert cache.shape == (len(ds), 3, 32, 32) and cache.dtype == np.uint8
    for i in range(len(ds)):
        ref = (ds[i][KEY] * 255).round().to(torch.uint8).numpy()
        assert np.array_equal(cache[i], ref), i
    assert build_frame_cache(video_dataset, KEY, 32, tmp_path) == path  # reused
    small = build_frame_cache(video_dataset, KEY, 16, tmp_path)
    assert small != path and open_frame_cache(small).shape[2:] == (16, 16)
    with pytest.raises(KeyError, match="no feature 'observation.images.other'"):
        build_frame_cache(video_dataset, "observation.images.other", 32, tmp_path)
