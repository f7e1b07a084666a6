"""Input episodes an MCAP / HDF5 conversion rejects are rows of the ``raw_episodes`` stage.

Real bad inputs (ROS 2 bags written by rosbags' rosbag2 writer: images that change size
mid-episode, a camera topic the bag lacks; a LIBERO file with mismatched lengths and an
empty demo) go through the real ``raw_episodes`` asset, materialized from the shell with
``dagster asset materialize`` against a real Dagster instance (the partitions come from the
config, read when the code location loads). Each rejected input is one row of
``raw/<source>/rejected.parquet`` with its reason, the step metadata counts it, the index
holds only the written episodes, and the report's "episodes in / kept / rejected by reason"
counts it.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import dagster as dg
import h5py
import polars as pl
import pytest
import yaml

from finevla_pipeline.report.collect import source_data
from finevla_pipeline.sources.h5_layouts import write_libero
from finevla_pipeline.sources.robot_bags import BagSpec, topic_map, write_bag
from finevla_pipeline.sources.writer import REJECTED_SCHEMA, read_conversion, rejected_inputs

REPO = Path(__file__).resolve().parents[2]


def _empty(group: h5py.Group) -> None:
    """Every dataset under ``group`` replaced by one of the same dtype with 0 rows."""
    names: list[str] = []
    group.visititems(lambda name, obj: names.append(name) if isinstance(obj, h5py.Dataset)
                     else None)
    for name in names:
        shape, dtype = group[name].shape, group[name].dtype
        del group[name]
        group.create_dataset(name, shape=(0, *shape[1:]), dtype=dtype)


def _config(tmp: Path) -> str:
    bags = tmp / "bags"
    for ep in range(2):
        write_bag(bags / f"ep{ep}", BagSpec(seconds=2.0, seed=ep, image_size=(48, 64)))
    write_bag(bags / "ep7_resized", BagSpec(seconds=2.0, faults=("image_resize",),
                                            image_size=(48, 64)))
    write_bag(bags / "ep8_no_camera", BagSpec(seconds=2.0, camera=False))
    demo = write_libero(tmp / "libero" / "demo.hdf5", n_demos=3, length=20, image=16)
    with h5py.File(demo, "a") as f:
        acts = f["data/demo_1/actions"][()]
        del f["data/demo_1/actions"]
        f["data/demo_1/actions"] = acts[:15]  # 20 observations, 15 actions
        f.copy(f["data/demo_0"], "data/demo_3", shallow=False)  # an empty demo: 0 rows
        _empty(f["data/demo_3"])
    mcap = {**topic_map(), "task": "pick up the red block"}
    mcap.pop("task_topic")
    cfg = tmp / "finevla.yaml"
    cfg.write_text(yaml.safe_dump({"data_root": str(tmp / "data"), "sources": [
        {"name": "ros", "format": "mcap", "path": str(bags), "mcap": mcap,
         "preset": "ros2_panda_joints", "main_camera": "observation.images.wrist"},
        {"name": "libero", "format": "hdf5", "path": str(demo), "preset": "libero_panda",
         "main_camera": "observation.images.agentview"},
    ]}, sort_keys=False))
    return str(cfg)


def _materialize(cfg: str, home: Path, select: str, partition: str) -> dict:
    """``dagster asset materialize`` from the shell; the latest ``raw_episodes`` metadata of
    ``partition`` read back from the instance."""
    dagster = str(Path(sys.executable).with_name("dagster"))
    env = {**os.environ, "FINEVLA_CONFIG": cfg, "DAGSTER_HOME": str(home)}
    proc = subprocess.run(
        [dagster, "asset", "materialize", "-m", "finevla_pipeline.definitions",
         "--select", select, "--partition", partition],
        env=env, cwd=REPO, capture_output=True, text=True, timeout=600, check=False)
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-5000:]
    inst = dg.DagsterInstance.from_config(str(home))
    rec = inst.fetch_materializations(dg.AssetRecordsFilter(
        asset_key=dg.AssetKey("raw_episodes"), asset_partitions=[partition]), limit=1).records[0]
    meta = rec.asset_materialization.metadata
    return {k: getattr(v, "value", v) for k, v in meta.items()}


def _rejected(data: Path, source: str) -> pl.DataFrame:
    return pl.read_parquet(data / "raw" / source / "rejected.parquet").sort("origin")


@pytest.mark.slow
def test_converter_rejections_are_rows_of_the_raw_stage_and_the_report(tmp_path, dagster_home):
    cfg, data = _config(tmp_path), tmp_path / "data"
    meta = _materialize(cfg, dagster_home, "raw_episodes,canonical_episodes", "ros")
    rej = _rejected(data, "ros")
    assert rej["origin"].to_list() == ["ep7_resized", "ep8_no_camera"]
    assert rej["reason_code"].to_list() == ["image_size_changed", "topic_missing"]
    assert rej["episode_id"].to_list() == ["ros/input:ep7_resized", "ros/input:ep8_no_camera"]
    assert set(rej["stage"]) == {"raw_episodes"} and not rej["kept"].any()
    assert "/camera/image_raw/compressed" in rej["reason"][1]
    # the same reasons as the converter's own table
    conv = read_conversion(data / "raw" / "ros" / "dataset").filter(~pl.col("kept"))
    assert sorted(conv["reason"]) == sorted(rej["reason"])
    index = pl.read_parquet(data / "raw" / "ros" / "index.parquet")
    assert index.height == 2 and index["episode_index"].to_list() == [0, 1]
    assert (meta["episodes_in"], meta["episodes"], meta["rejected"]) == (4, 2, 2)
    assert meta["rejected_by_reason"] == {"image_size_changed": 1, "topic_missing": 1}
    report = source_data(data, "ros")
    assert report["episodes_in"] == 4
    assert report["kept"] + report["rejected"] == 4
    assert report["rejected_by_reason"]["image_size_changed"] == 1
    assert report["rejected_by_reason"]["topic_missing"] == 1


@pytest.mark.slow
def test_hdf5_rejections_through_the_asset(tmp_path, dagster_home):
    cfg, data = _config(tmp_path), tmp_path / "data"
    meta = _materialize(cfg, dagster_home, "raw_episodes", "libero")
    rej = _rejected(data, "libero")
    assert rej["origin"].to_list() == ["demo.hdf5:data/demo_1", "demo.hdf5:data/demo_3"]
    assert rej["reason_code"].to_list() == ["length_mismatch", "empty_episode"]
    assert "actions=15" in rej["reason"][0]
    assert (meta["episodes_in"], meta["episodes"], meta["rejected"]) == (4, 2, 2)
    assert pl.read_parquet(data / "raw" / "libero" / "index.parquet").height == 2
    report = source_data(data, "libero")
    assert report["episodes_in"] == 4


def test_a_source_without_a_conversion_table_has_no_rejected_rows(tmp_path):
    empty = rejected_inputs(None, "g1")
    assert empty.height == 0 and empty.schema == pl.Schema(REJECTED_SCHEMA)
    assert rejected_inputs(tmp_path, "g1").height == 0  # a dataset dir without the table
