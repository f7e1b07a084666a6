"""An MCAP source and an HDF5 source through the DAG from the shell (raw -> drafts).

ROS 2 bags written by rosbags' rosbag2 writer (one with a fault) and a LIBERO demo file (one
demo broken) are configured as two sources; ``dagster asset materialize`` runs every asset
up to ``annotation_drafts`` for each partition. Each stage's output is checked: the converted
LeRobot dataset and its conversion table (the bad inputs rejected with their reasons), the raw
index, the canonical episodes, the clusters, the representatives and the drafts.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import h5py
import polars as pl
import pytest
import yaml

from finevla_pipeline.sources.h5_layouts import write_libero
from finevla_pipeline.sources.robot_bags import BagSpec, topic_map, write_bag
from finevla_pipeline.sources.writer import read_conversion

REPO = Path(__file__).resolve().parents[2]


def _inputs(tmp: Path) -> dict:
    for ep in range(4):
        write_bag(tmp / "bags" / f"ep{ep}", BagSpec(seconds=2.5, seed=ep, image_size=(48, 64)))
    write_bag(tmp / "bags" / "ep9_gap", BagSpec(seconds=2.5, faults=("gap",), image_size=(48, 64)))
    demo = write_libero(tmp / "libero" / "demo.hdf5", n_demos=5, length=40, image=32)
    with h5py.File(demo, "a") as f:  # demo_4 loses a key
        del f["data/demo_4/obs/gripper_states"]
    mcap = {**topic_map(), "task": "pick up the red block"}
    mcap.pop("task_topic")
    return {"data_root": str(tmp / "data"), "sources": [
        {"name": "ros", "format": "mcap", "path": str(tmp / "bags"), "mcap": mcap,
         "preset": "ros2_panda_joints", "main_camera": "observation.images.wrist"},
        {"name": "libero", "format": "hdf5", "path": str(demo), "preset": "libero_panda",
         "main_camera": "observation.images.agentview"},
    ]}


def _materialize(env: dict, partition: str) -> None:
    dagster = str(Path(sys.executable).with_name("dagster"))
    proc = subprocess.run(
        [dagster, "asset", "materialize", "-m", "finevla_pipeline.definitions",
         "--select", "*annotation_drafts", "--partition", partition],
        env=env, cwd=REPO, capture_output=True, text=True, timeout=900, check=False)
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-5000:]


def _check_stages(data: Path, source: str, kept: int, rejected: tuple[str, str]) -> None:
    conv = read_conversion(data / "raw" / source / "dataset")
    assert conv["kept"].sum() == kept
    bad = conv.filter(~pl.col("kept")).row(0, named=True)
    assert (bad["origin"], bad["reason_code"]) == rejected, bad["reason"]
    index = pl.read_parquet(data / "raw" / source / "index.parquet")
    assert index.height == kept and set(index["video_status"]) == {"ok"}
    episodes = pl.read_parquet(data / "canonical" / source / "episodes.parquet")
    assert sorted(episodes["episode_id"]) == sorted(index["episode_id"])
    assert episodes["kept"].sum() >= kept - 1, episodes.select("episode_id", "reason")
    clusters = pl.read_parquet(data / "clusters" / f"{source}.parquet")
    assert set(clusters["episode_id"]) == set(episodes.filter(pl.col("kept"))["episode_id"])
    reps = pl.read_parquet(data / "reps" / f"{source}.parquet").filter(pl.col("is_representative"))
    drafts = pl.read_parquet(data / "drafts" / f"{source}.parquet")
    assert reps.height >= 1 and set(drafts["episode_id"]) == set(reps["episode_id"])
    assert (drafts["status"] == "ok").all(), drafts.select("episode_id", "status")


@pytest.mark.slow
def test_mcap_and_hdf5_sources_from_raw_to_drafts(tmp_path, dagster_home):
    cfg = tmp_path / "finevla.yaml"
    cfg.write_text(yaml.safe_dump(_inputs(tmp_path), sort_keys=False))
    env = {**os.environ, "FINEVLA_CONFIG": str(cfg), "DAGSTER_HOME": str(dagster_home)}
    for partition in ("ros", "libero"):
        _materialize(env, partition)
    data = tmp_path / "data"
    _check_stages(data, "ros", 4, ("ep9_gap", "stamp_gap"))
    _check_stages(data, "libero", 4, ("demo.hdf5:data/demo_4", "key_missing"))
