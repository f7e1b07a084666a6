"""``format: hdf5``: robomimic/LIBERO, ALOHA/ACT (raw and JPEG-compressed) and a real
ManiSkill RecordEpisode recording become LeRobot v3.0 datasets; bad files are rejected per
episode with the key named, or fail listing what the file holds."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest

from finevla_pipeline.canonical.canonicalize import canonicalize_episode
from finevla_pipeline.config import Hdf5Spec, load_preset
from finevla_pipeline.sources.h5_layouts import (
    record_maniskill,
    write_aloha,
    write_libero,
    write_robomimic,
)
from finevla_pipeline.sources.hdf5 import Hdf5SourceError, prepare_hdf5
from finevla_pipeline.sources.lerobot import build_index, open_dataset
from finevla_pipeline.sources.writer import ConversionError, read_conversion


def _convert(tmp_path: Path, src: Path, spec: Hdf5Spec | None = None) -> Path:
    return prepare_hdf5(src, spec or Hdf5Spec(), tmp_path / "out", "finevla/test_hdf5")


def _frame(out: Path, episode: int, i: int, key: str) -> np.ndarray:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("finevla/test_hdf5", root=out)
    item = ds[int(ds.meta.episodes[episode]["dataset_from_index"]) + i]
    return (item[key].numpy().transpose(1, 2, 0) * 255).astype(np.float64)


def test_libero_file_converts_with_its_instruction_and_both_cameras(tmp_path):
    src = write_libero(tmp_path / "libero" / "demo.hdf5", n_demos=2, length=30)
    out = _convert(tmp_path, src)
    index = build_index(out, "libero")
    assert index["length"].to_list() == [30, 30]
    assert set(index["task"]) == {"put the black bowl on the plate"}
    info = json.loads((out / "meta" / "info.json").read_text())
    assert info["fps"] == 20
    assert {"observation.images.agentview", "observation.images.eye_in_hand"} <= set(info["features"])
    vec = open_dataset(out).vectors(1)
    with h5py.File(src) as f:
        g = f["data/demo_1/obs"]
        want = np.concatenate([g["joint_states"][()], g["ee_states"][()], g["gripper_states"][()]], 1)
        np.testing.assert_allclose(vec["observation.state"], want, atol=1e-6)
        np.testing.assert_allclose(vec["action"], f["data/demo_1/actions"][()], atol=1e-6)
    assert info["features"]["observation.state"]["shape"] == [15]
    canon = canonicalize_episode(vec, load_preset("libero_panda"), episode_id="libero/1")
    assert canon is not None  # the preset covers every dimension of the converted vectors


def test_robomimic_file_takes_the_env_name_as_task(tmp_path):
    out = _convert(tmp_path, write_robomimic(tmp_path / "rm" / "low_dim.hdf5", n_demos=2))
    index = build_index(out, "rm")
    assert set(index["task"]) == {"Lift"} and index.height == 2
    assert json.loads((out / "meta" / "info.json").read_text())[
        "features"]["observation.state"]["shape"] == [16]


@pytest.mark.parametrize("compress", [False, True])
def test_aloha_episodes_raw_and_jpeg_compressed(tmp_path, compress):
    from finevla_pipeline.sources.robot_bags import frame_image

    write_aloha(tmp_path / "aloha", n_episodes=2, length=40, compress=compress)
    out = _convert(tmp_path, tmp_path / "aloha", Hdf5Spec(task="fold the towel"))
    index = build_index(out, "aloha")
    assert index["length"].to_list() == [40, 40] and set(index["video_status"]) == {"ok"}
    assert json.loads((out / "meta" / "info.json").read_text())["fps"] == 50
    vec = open_dataset(out).vectors(0)
    assert vec["observation.state"].shape == (40, 14) and vec["action"].shape == (40, 14)
    got = _frame(out, 1, 20, "observation.images.top")
    want = frame_image(20, (48, 64), 1).astype(np.float64)
    assert np.abs(got - want).mean() < 12  # h264 (and JPEG) are lossy; a wrong frame is ~50


def test_a_task_is_required_where_the_file_records_none(tmp_path):
    write_aloha(tmp_path / "aloha", n_episodes=1, length=10)
    with pytest.raises(ConversionError, match=r"task_missing.*set hdf5\.task"):
        _convert(tmp_path, tmp_path / "aloha")


@pytest.mark.sim
def test_a_real_maniskill_recording_converts(tmp_path):
    from finevla_policy.sim.vulkan import vulkan_status

    ok, why = vulkan_status()
    if not ok:
        pytest.skip(why)
    traj = record_maniskill(tmp_path / "ms", episodes=2, steps=8)
    out = _convert(tmp_path, traj, Hdf5Spec(fps=10))
    index = build_index(out, "ms")
    assert index["length"].to_list() == [8, 8] and set(index["task"]) == {"FineVLA-Color-v1"}
    vec = open_dataset(out).vectors(0)
    with h5py.File(traj) as f:
        np.testing.assert_allclose(vec["observation.state"], f["traj_0/obs/agent/qpos"][:8], atol=1e-6)
        np.testing.assert_allclose(vec["action"], f["traj_0/actions"][()], atol=1e-6)
    canonicalize_episode(vec, load_preset("maniskill_record_panda"), episode_id="ms/0")


# -- bad input --------------------------------------------------------------------------------


def _broken_libero(tmp_path: Path) -> Path:
    src = write_libero(tmp_path / "bad" / "demo.hdf5", n_demos=3, length=20, image=16)
    with h5py.File(src, "a") as f:
        del f["data/demo_1/obs/joint_states"]
        acts = f["data/demo_2/actions"][()]
        del f["data/demo_2/actions"]
        f["data/demo_2/actions"] = acts[:15]
        empty = f.create_group("data/demo_3")
        obs = empty.create_group("obs")
        for k in ("joint_states", "ee_states", "gripper_states"):
            obs.create_dataset(k, shape=(0, 2), dtype="f8")
        empty.create_dataset("actions", shape=(0, 7), dtype="f8")
    return src


def test_missing_keys_mismatched_lengths_and_empty_demos_are_rejected(tmp_path):
    out = _convert(tmp_path, _broken_libero(tmp_path), Hdf5Spec(cameras={}))
    conv = read_conversion(out).sort("origin")
    assert conv["kept"].to_list() == [True, False, False, False]
    reasons = dict(zip(conv["origin"], conv["reason"], strict=True))
    assert reasons["demo.hdf5:data/demo_1"].startswith("key_missing: ")
    assert "data/demo_1: obs/joint_states not found" in reasons["demo.hdf5:data/demo_1"]
    assert reasons["demo.hdf5:data/demo_2"].startswith("length_mismatch: ")
    assert "actions=15" in reasons["demo.hdf5:data/demo_2"]
    assert reasons["demo.hdf5:data/demo_3"].startswith("empty_episode: ")
    assert build_index(out, "bad").height == 1


def test_a_file_matching_no_layout_lists_what_it_holds(tmp_path):
    path = tmp_path / "odd.h5"
    with h5py.File(path, "w") as f:
        f["poses"] = np.zeros((3, 7))
        f.create_group("meta")
    with pytest.raises(Hdf5SourceError, match=r"odd\.h5: matches no HDF5 layout.*found: meta, poses"):
        _convert(tmp_path, path)
