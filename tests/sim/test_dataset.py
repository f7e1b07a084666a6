"""A generated dataset loads with LeRobotDataset, decodes, has images, xyzw quaternions."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import polars as pl
import pytest

pytestmark = pytest.mark.sim


@pytest.fixture(scope="module")
def color_ds(tmp_path_factory) -> tuple[Path, object]:
    from finevla_pipeline.config import SimSpec
    from finevla_policy.sim.dataset import generate_dataset

    spec = SimSpec(tasks=["color"], episodes_per_variant=1, seed=2, cameras=["base_camera"],
                   image_size=64)
    out = tmp_path_factory.mktemp("sim") / "dataset"
    return generate_dataset(spec, out, source="simtest", progress=False), spec


def test_loads_decodes_and_images_are_not_blank(color_ds):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    path, _ = color_ds
    ds = LeRobotDataset("finevla/simtest", root=path)
    assert ds.num_episodes == 2 and ds.fps == 10
    assert set(ds.meta.tasks.index) == {"Put a cube in the green zone."}
    for i in (0, ds.num_frames - 1):
        img = ds[i]["observation.images.base_camera"]
        assert tuple(img.shape) == (3, 64, 64)
        assert 0.1 < float(img.mean()) < 0.9 and float(img.std()) > 0.05


def test_quaternions_are_unit_xyzw(color_ds):
    from finevla_pipeline.config import load_preset

    path, _ = color_ds
    frames = pl.read_parquet(next((path / "data").rglob("*.parquet")))
    state = np.stack(frames["observation.state"].to_numpy())
    action = np.stack(frames["action"].to_numpy())
    fm = load_preset("maniskill_panda_eef")
    eef = next(s for s in fm.slices if s.kind == "eef")
    for arr, ref in ((state, eef.state), (action, eef.action)):
        q = arr[:, ref.start + 3: ref.stop]
        np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-4)
        assert (q[:, 3] >= 0).all()
        # the TCP points down: qx dominates (180 deg about x), so w is the last slot
        assert np.abs(q[0, 0]) > 0.9
    env = np.stack(frames["observation.environment_state"].to_numpy()).reshape(len(frames), 2, 7)
    np.testing.assert_allclose(np.linalg.norm(env[:, :, 3:], axis=2), 1.0, atol=1e-4)


def test_ground_truth_table(color_ds):
    path, _ = color_ds
    gt = pl.read_parquet(path / "ground_truth.parquet")
    assert gt["episode_id"].to_list() == ["simtest/0", "simtest/1"]
    assert gt["episode_index"].to_list() == [0, 1]
    assert set(gt["variant"]) == {"red", "blue"} and gt["success"].all()
    row = gt.row(0, named=True)
    assert row["raw_instruction"] == "Put a cube in the green zone."
    assert "cube" in row["fg_instruction"] and row["fg_instruction"] != row["raw_instruction"]
    steps = json.loads(row["steps"])
    assert [s["start"] for s in steps] == row["step_starts"] and steps[-1]["end"] == row["length"]
    assert len(steps[0]["facts"]) == 10
    assert json.loads(row["labels"])["target_object"] == json.loads(row["detected"])["lifted_object"]


def test_cached_by_hash(color_ds):
    from finevla_policy.sim.dataset import generate_dataset

    path, spec = color_ds
    t0 = time.perf_counter()
    assert generate_dataset(spec, path, source="simtest", progress=False) == path
    assert time.perf_counter() - t0 < 1.0


def test_cli_render_writes_a_strip(color_ds, tmp_path):
    import cv2

    from finevla_policy.sim.cli import main

    path, _ = color_ds
    out = tmp_path / "strip.png"
    assert main(["render", str(path), "--episode", "1", "--out", str(out), "--frames", "4"]) == 0
    img = cv2.imread(str(out))
    assert img is not None and img.shape[1] == 4 * 160 and img.std() > 10


def test_lost_video_frames_are_caught(tmp_path):
    """A recording whose video segment is shorter than its episode (LeRobot's streaming
    encoder drops frames when its queue is full) fails generation, naming the episode."""
    import json

    import polars as pl
    import pytest

    from finevla_policy.sim.dataset import check_video_segments

    (tmp_path / "meta" / "episodes" / "chunk-000").mkdir(parents=True)
    (tmp_path / "meta" / "info.json").write_text(json.dumps(
        {"fps": 10, "features": {"observation.images.cam": {"dtype": "video"}}}))
    k = "videos/observation.images.cam/"
    table = pl.DataFrame({"episode_index": [0, 1], "length": [62, 71],
                          k + "from_timestamp": [0.0, 6.2], k + "to_timestamp": [6.2, 13.1]})
    table.write_parquet(tmp_path / "meta" / "episodes" / "chunk-000" / "file-000.parquet")
    with pytest.raises(RuntimeError, match=r"episode 1: .* has 69 frames, the episode 71"):
        check_video_segments(tmp_path)
    table.with_columns(pl.Series(k + "to_timestamp", [6.2, 13.3])).write_parquet(
        tmp_path / "meta" / "episodes" / "chunk-000" / "file-000.parquet")
    check_video_segments(tmp_path)  # consistent: no error
