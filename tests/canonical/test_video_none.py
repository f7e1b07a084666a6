# ruff: noqa: F811  -- pytest fixtures imported from ingest_helpers
"""A source without videos (``video: none``) through raw -> canonical -> dtw -> clusters -> drafts.

The dataset is a real LeRobot v3.0 dataset written with ``LeRobotDataset.create`` (camera
features declared, as a recorded dataset has them) whose ``videos/`` folder is then removed,
as when a dataset is shipped or downloaded without its videos. By default every episode is
rejected ``video_missing``; with ``video: none`` the video gate is skipped, every episode is
``video_status: skipped`` and the signal annotator drafts the representatives. The assets run
through ``dg.materialize`` against a real Dagster instance.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import dagster as dg
import polars as pl
import pytest
from ingest_helpers import (  # noqa: F401 -- fixtures
    field_map_yaml,
    g1_subset_v21,
    synthetic_ds,
    write_config,
)

from finevla_pipeline.annotate.pipeline import make_context
from finevla_pipeline.assets import annotate, dedupe, ingest
from finevla_pipeline.assets.common import FineVLAResource
from finevla_pipeline.canonical.pipeline import canonicalize_source
from finevla_pipeline.config import Thresholds, load_config
from finevla_pipeline.sources.lerobot import (
    VIDEO_SKIPPED,
    SourceError,
    build_index,
    open_dataset,
    prepare_lerobot,
    source_hash,
)
from finevla_pipeline.sources.synthetic import SyntheticSpec, default_field_map, write_dataset
from finevla_pipeline.storage import DataRoot

PARTITION = "g1"  # a partition of the repository's finevla.yaml; the config below redefines it
ASSETS = [*ingest.ASSETS, *dedupe.ASSETS, *annotate.ASSETS]


@pytest.fixture(scope="module")
def videoless_ds(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """6 episodes x 45 frames (1.5 s), one camera declared in info.json, no mp4 on disk."""
    out = tmp_path_factory.mktemp("videoless") / "ds"
    write_dataset(out, SyntheticSpec(n_episodes=6, length=45, video=True))
    assert open_dataset(out).video_keys, "the fixture must declare a camera"
    shutil.rmtree(out / "videos")
    return out


def _config(tmp_path: Path, dataset: Path, video: str | None) -> Path:
    src = {"name": PARTITION, "format": "lerobot", "path": str(dataset),
           "field_map": field_map_yaml(default_field_map())}
    if video is not None:
        src["video"] = video
    tmp_path.mkdir(parents=True, exist_ok=True)
    return write_config(tmp_path / "finevla.yaml", tmp_path / "data", [src])


def _materialize(cfg: Path, instance: dg.DagsterInstance, assets=ASSETS
                 ) -> dg.ExecuteInProcessResult:
    return dg.materialize(assets, partition_key=PARTITION, instance=instance,
                          resources={"finevla": FineVLAResource(config_path=str(cfg))},
                          raise_on_error=False)


def _meta(result: dg.ExecuteInProcessResult, asset: str) -> dict:
    mat = result.asset_materializations_for_node(asset)[0]
    return {k: v.value for k, v in mat.metadata.items()}


def test_default_rejects_every_episode_video_missing(tmp_path: Path, videoless_ds: Path) -> None:
    th = Thresholds()
    index = build_index(videoless_ds, "s")
    assert set(index["video_status"]) == {"missing"}
    _, episodes = canonicalize_source(videoless_ds, index, default_field_map(), th, "s",
                                      progress=False)
    assert set(episodes["reason_code"]) == {"video_missing"}
    assert "not found" in episodes["reason"][0] and ".mp4" in episodes["reason"][0]


def test_video_none_skips_the_gate_keeps_the_length_check(videoless_ds: Path) -> None:
    th = Thresholds(min_seconds=1.6)  # the episodes are 1.5 s: too short, video or not
    index = build_index(videoless_ds, "s", video="none")
    assert set(index["video_status"]) == {VIDEO_SKIPPED}
    assert index["cameras"].to_list() == [[]] * 6
    _, episodes = canonicalize_source(videoless_ds, index, default_field_map(), th, "s",
                                      progress=False, video="none")
    assert set(episodes["reason_code"]) == {"too_short"}
    frames, episodes = canonicalize_source(videoless_ds, index, default_field_map(),
                                           Thresholds(), "s", progress=False, video="none")
    assert episodes["kept"].all() and set(episodes["video_status"]) == {VIDEO_SKIPPED}
    assert episodes["video_frames"].null_count() == 6 and frames.height == 6 * 45


def test_video_none_on_a_dataset_without_camera_features(synthetic_ds: Path) -> None:
    index = build_index(synthetic_ds, "s", video="none")
    _, episodes = canonicalize_source(synthetic_ds, index, default_field_map(), Thresholds(),
                                      "s", progress=False, video="none")
    assert episodes["kept"].all() and set(episodes["video_status"]) == {VIDEO_SKIPPED}


def test_v21_without_videos_is_converted_without_cameras(tmp_path: Path) -> None:
    src = g1_subset_v21(tmp_path / "src", n=2)
    shutil.rmtree(src / "videos")
    before = source_hash(src)
    with pytest.raises(SourceError, match="episode_000000.mp4"):
        prepare_lerobot(src, tmp_path / "out", "test/g1")
    prep = prepare_lerobot(src, tmp_path / "out", "test/g1", video="none")
    assert prep.converted and source_hash(src) == before  # the hard links were not written
    assert open_dataset(prep.dataset_dir).video_keys == []
    index = build_index(prep.dataset_dir, "g1", video="none")
    assert index.height == 2 and set(index["video_status"]) == {VIDEO_SKIPPED}
    assert not prepare_lerobot(src, tmp_path / "out", "test/g1", video="none").converted


def test_vlm_modes_refused_without_video(tmp_path: Path, videoless_ds: Path) -> None:
    cfg = load_config(_config(tmp_path, videoless_ds, "none"))
    src = cfg.source(PARTITION)
    ctx, workers = make_context(cfg, src, DataRoot(cfg.root))
    assert ctx.client is None and workers == 1  # the signal annotator
    for mode in ("vlm", "hybrid"):
        with pytest.raises(ValueError, match="video: none"):
            make_context(cfg, src, DataRoot(cfg.root), mode)


def test_unknown_video_setting_names_the_field(tmp_path: Path, videoless_ds: Path) -> None:
    with pytest.raises(Exception, match="video"):
        load_config(_config(tmp_path, videoless_ds, "skip"))


@pytest.mark.slow
def test_dag_without_video_from_raw_to_drafts(tmp_path: Path, videoless_ds: Path) -> None:
    with dg.instance_for_test() as instance:
        failed = _materialize(_config(tmp_path / "default", videoless_ds, None), instance,
                              ingest.ASSETS)
        assert not failed.success  # every episode video_missing: the partition fails
        result = _materialize(_config(tmp_path, videoless_ds, "none"), instance)
        assert result.success
        raw, canon = _meta(result, "raw_episodes"), _meta(result, "canonical_episodes")
        drafts_meta = _meta(result, "annotation_drafts")
    assert raw["video_status"] == {VIDEO_SKIPPED: 6}
    assert canon["kept"] == 6 and canon["video_status"] == {VIDEO_SKIPPED: 6}
    assert canon["video_gate"].startswith("skipped: the source's config says video: none")
    root = DataRoot(tmp_path / "data")
    episodes = pl.read_parquet(root.canonical_episodes(PARTITION))
    assert episodes["kept"].all() and set(episodes["video_status"]) == {VIDEO_SKIPPED}
    clusters = pl.read_parquet(root.clusters(PARTITION))
    assert set(clusters["episode_id"]) == set(episodes["episode_id"])
    reps = pl.read_parquet(root.reps(PARTITION)).filter(pl.col("is_representative"))
    drafts = pl.read_parquet(root.drafts(PARTITION))
    assert reps.height >= 1 and set(drafts["episode_id"]) == set(reps["episode_id"])
    assert (drafts["status"] == "ok").all(), drafts.select("episode_id", "status")
    assert (drafts["n_steps"] >= 1).all() and drafts_meta["ok"] == drafts.height
