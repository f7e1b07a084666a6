# ruff: noqa: F811  -- pytest fixtures imported from ingest_helpers
"""LeRobot sources: v2.1 conversion (real G1 data), v3.0 in place, index, vectors, bad input."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import polars as pl
import pyarrow.parquet as pq
import pytest
from ingest_helpers import (  # noqa: F401 -- fixtures
    copy_ds,
    data_file,
    g1_converted,
    g1_subset_v21,
    need_g1,
    synthetic_ds,
    synthetic_video_ds,
)

from finevla_pipeline.sources.lerobot import (
    INDEX_COLUMNS,
    DataFileError,
    SourceError,
    build_index,
    load_episode_vectors,
    open_dataset,
    prepare_lerobot,
    source_hash,
    validate_v21,
)
from finevla_pipeline.sources.synthetic import SyntheticSpec, episode_vectors, write_dataset

# -- real G1 (v2.1) ------------------------------------------------------------------------


def test_g1_converted_index(g1_converted: Path) -> None:
    df = build_index(g1_converted, "g1")
    assert tuple(df.columns) == INDEX_COLUMNS
    assert df.height == 12 and int(df["length"].sum()) == 3649
    assert df["episode_id"].to_list() == [f"g1/{i}" for i in range(12)]
    assert set(df["task"]) == {"Pick up the yellow bottle on the table."}
    assert df["cameras"][0].to_list() == ["observation.images.cam_high"]
    assert set(df["video_status"]) == {"ok"} and set(df["fps"]) == {30.0}
    assert df.schema["cameras"] == pl.List(pl.String)


def test_g1_vectors_match_source(g1_converted: Path) -> None:
    src = pq.read_table(need_g1() / "data/chunk-000/episode_000004.parquet").to_pandas()
    v = load_episode_vectors(g1_converted, 4)
    assert v["observation.state"].shape == (348, 26) and v["action"].shape == (348, 26)
    np.testing.assert_array_equal(v["action"], np.stack(src["action"]).astype(np.float64))
    np.testing.assert_array_equal(v["frame_index"], np.arange(348))


def test_g1_iter_vectors_equals_filtered_reads(g1_converted: Path) -> None:
    ds = open_dataset(g1_converted)
    seen = []
    for ep, vec in ds.iter_vectors():
        assert not isinstance(vec, Exception)
        seen.append(ep)
        if ep in (0, 11):
            np.testing.assert_array_equal(vec["observation.state"],
                                          load_episode_vectors(g1_converted, ep)["observation.state"])
    assert seen == list(range(12))


def test_v21_conversion_leaves_source_alone_and_is_cached(tmp_path: Path) -> None:
    src = g1_subset_v21(tmp_path / "src")
    before = source_hash(src)
    out = tmp_path / "root" / "raw" / "g1" / "dataset"
    first = prepare_lerobot(src, out, "test/g1")
    assert first.converted and first.dataset_dir == out
    assert source_hash(src) == before  # never modified
    assert json.loads((out / "meta" / "info.json").read_text())["codebase_version"] == "v3.0"
    assert not list(out.parent.glob(".*"))  # no leftovers (work dirs, _old copies)
    again = prepare_lerobot(src, out, "test/g1")
    assert not again.converted  # cached by content hash
    # a changed source is converted again
    for name in ("tasks.jsonl", "episodes.jsonl"):
        f = src / "meta" / name
        f.write_text(f.read_text().replace("yellow", "red"))
    third = prepare_lerobot(src, out, "test/g1")
    assert third.converted
    assert build_index(out, "g1")["task"][0] == "Pick up the red bottle on the table."


def test_v21_without_episodes_stats_is_converted(tmp_path: Path) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    src = g1_subset_v21(tmp_path / "src", n=2)
    (src / "meta" / "episodes_stats.jsonl").unlink()
    prep = prepare_lerobot(src, tmp_path / "out", "test/g1")
    assert prep.converted and prep.stats_computed
    assert not (src / "meta" / "episodes_stats.jsonl").exists()  # computed on the copy only
    ds = LeRobotDataset("test/g1", root=prep.dataset_dir)
    assert len(ds) == 290 + 342
    stats = ds.meta.stats
    assert stats["action"]["mean"].shape == (26,)
    assert np.all((stats["observation.images.cam_high"]["mean"] > 0)
                  & (stats["observation.images.cam_high"]["mean"] < 1))


def test_v21_corrupt_parquet_names_file_and_recovers(tmp_path: Path) -> None:
    src = g1_subset_v21(tmp_path / "src", n=2)
    bad = src / "data/chunk-000/episode_000001.parquet"
    good = bad.read_bytes()
    bad.write_bytes(good[: len(good) // 2])
    out = tmp_path / "out"
    with pytest.raises(SourceError, match="episode_000001.parquet"):
        prepare_lerobot(src, out, "test/g1")
    assert not out.exists()  # nothing half-written
    bad.write_bytes(good)
    assert prepare_lerobot(src, out, "test/g1").converted


def test_v21_non_contiguous_indices_name_file(tmp_path: Path) -> None:
    src = g1_subset_v21(tmp_path / "src", n=3)
    eps = src / "meta" / "episodes.jsonl"
    fixed = eps.read_text()
    rows = [json.loads(x) for x in fixed.splitlines()]
    rows[2]["episode_index"] = 5
    eps.write_text("".join(json.dumps(r) + "\n" for r in rows))
    # 3 episodes must be 0..2: index 2 is missing (not 2, 3, 4: 5 is past the end)
    with pytest.raises(SourceError,
                       match=r"episodes\.jsonl.*contiguous 0\.\.2.*missing \[2\], repeated \[\]"):
        prepare_lerobot(src, tmp_path / "out", "test/g1")
    eps.write_text(fixed)
    assert validate_v21(src)["codebase_version"] == "v2.1"


def test_v21_empty_dataset_names_file(tmp_path: Path) -> None:
    src = g1_subset_v21(tmp_path / "src", n=1)
    (src / "meta" / "episodes.jsonl").write_text("")
    with pytest.raises(SourceError, match=r"episodes\.jsonl: empty dataset"):
        prepare_lerobot(src, tmp_path / "out", "test/g1")


def test_v21_missing_video_names_file(tmp_path: Path) -> None:
    src = g1_subset_v21(tmp_path / "src", n=2)
    (src / "videos/chunk-000/observation.images.cam_high/episode_000001.mp4").unlink()
    with pytest.raises(SourceError, match="episode_000001.mp4"):
        prepare_lerobot(src, tmp_path / "out", "test/g1")


# -- v3.0 -----------------------------------------------------------------------------------


def test_v30_used_in_place(synthetic_video_ds: Path, tmp_path: Path) -> None:
    before = source_hash(synthetic_video_ds)
    prep = prepare_lerobot(synthetic_video_ds, tmp_path / "out", "test/syn")
    assert prep.dataset_dir == synthetic_video_ds and not prep.converted
    assert not (tmp_path / "out").exists()
    assert source_hash(synthetic_video_ds) == before
    df = build_index(synthetic_video_ds, "syn")
    assert df["episode_index"].to_list() == [0, 1, 2] and set(df["length"]) == {45}
    assert df["cameras"][0].to_list() == ["observation.images.cam_main"]


def test_v30_vectors_are_the_written_motion(synthetic_ds: Path) -> None:
    spec = SyntheticSpec(n_episodes=4, length=40)
    want, _ = episode_vectors(spec, 2, 40)
    got = load_episode_vectors(synthetic_ds, 2)
    np.testing.assert_allclose(got["observation.state"], want["observation.state"], atol=1e-6)
    np.testing.assert_allclose(got["action"], want["action"], atol=1e-6)
    assert build_index(synthetic_ds, "s")["video_status"].to_list() == ["none"] * 4


def test_v30_corrupt_parquet_names_file(synthetic_ds: Path, tmp_path: Path) -> None:
    ds = copy_ds(synthetic_ds, tmp_path / "ds")
    path = data_file(ds)
    good = path.read_bytes()
    path.write_bytes(b"not a parquet file" + good[100:])
    with pytest.raises(DataFileError, match=str(path)):
        load_episode_vectors(ds, 0)
    results = list(open_dataset(ds).iter_vectors())
    assert [e for e, _ in results] == [0, 1, 2, 3]
    assert all(isinstance(v, DataFileError) and str(path) in str(v) for _, v in results)
    path.write_bytes(good)
    assert load_episode_vectors(ds, 0)["action"].shape == (40, 13)


def test_v30_non_contiguous_indices_name_file(synthetic_ds: Path, tmp_path: Path) -> None:
    ds = copy_ds(synthetic_ds, tmp_path / "ds")
    ep_file = ds / "meta/episodes/chunk-000/file-000.parquet"
    t = pq.read_table(ep_file)
    idx = t.column("episode_index").to_numpy().copy()
    idx[-1] = 7
    t = t.set_column(t.schema.get_field_index("episode_index"), "episode_index",
                     __import__("pyarrow").array(idx))
    pq.write_table(t, ep_file)
    with pytest.raises(SourceError, match=r"meta/episodes.*contiguous"):
        build_index(ds, "s")


def test_v30_empty_dataset_names_file(tmp_path: Path) -> None:
    out = write_dataset(tmp_path / "empty", SyntheticSpec(n_episodes=0))
    with pytest.raises(SourceError, match=r"info\.json: empty dataset"):
        prepare_lerobot(out, tmp_path / "x", "test/empty")


def test_unknown_version_and_missing_dir(tmp_path: Path, synthetic_ds: Path) -> None:
    with pytest.raises(SourceError, match="not found"):
        prepare_lerobot(tmp_path / "nope", tmp_path / "x", "t/x")
    ds = copy_ds(synthetic_ds, tmp_path / "ds")
    info = json.loads((ds / "meta/info.json").read_text())
    info["codebase_version"] = "v1.6"
    (ds / "meta/info.json").write_text(json.dumps(info))
    with pytest.raises(SourceError, match=r"info\.json: codebase_version 'v1.6'"):
        prepare_lerobot(ds, tmp_path / "x", "t/x")
    shutil.rmtree(ds / "meta")
    with pytest.raises(SourceError, match=r"info\.json: not found"):
        prepare_lerobot(ds, tmp_path / "x", "t/x")


def test_v21_info_without_features_names_the_file(tmp_path):
    import json

    import pytest

    from finevla_pipeline.sources.lerobot import SourceError, validate_v21

    meta = tmp_path / "ds" / "meta"
    meta.mkdir(parents=True)
    (meta / "info.json").write_text(json.dumps({"codebase_version": "v2.1", "fps": 30,
                                                "data_path": "x"}))
    (meta / "episodes.jsonl").write_text(json.dumps({"episode_index": 0, "length": 3}) + "\n")
    with pytest.raises(SourceError, match=r"info.json: no 'features' field"):
        validate_v21(tmp_path / "ds")
    (meta / "episodes.jsonl").write_text(json.dumps({"length": 3}) + "\n")
    with pytest.raises(SourceError, match=r"episodes.jsonl: line 1: no 'episode_index'"):
        validate_v21(tmp_path / "ds")
