# ruff: noqa: F811  -- pytest fixtures imported from ingest_helpers
"""raw_episodes + canonical_episodes through Dagster: in process, and from the shell (slow)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import dagster as dg
import polars as pl
import pytest
from ingest_helpers import (  # noqa: F401 -- fixtures
    REPO,
    copy_ds,
    field_map_yaml,
    need_g1,
    synthetic_video_ds,
    write_config,
)

from finevla_pipeline.assets.common import FineVLAResource
from finevla_pipeline.assets.ingest import ASSETS, CHECK_NAMES
from finevla_pipeline.sources.synthetic import default_field_map
from finevla_pipeline.storage import DataRoot

# "g1" is a partition of the repository's finevla.yaml (the partitions come from there at
# import time); the in-process tests point the resource at a temporary config whose "g1"
# source is a synthetic dataset.
PARTITION = "g1"


def _config(tmp_path: Path, dataset: Path) -> Path:
    return write_config(tmp_path / "finevla.yaml", tmp_path / "data", [{
        "name": PARTITION, "format": "lerobot", "path": str(dataset),
        "field_map": field_map_yaml(default_field_map()),
        "thresholds": {"min_seconds": 1.0}}])


def _materialize(cfg: Path, instance: dg.DagsterInstance) -> dg.ExecuteInJobResult:
    return dg.materialize(ASSETS, partition_key=PARTITION, instance=instance,
                          resources={"finevla": FineVLAResource(config_path=str(cfg))},
                          raise_on_error=False)


def _meta(result: dg.ExecuteInJobResult, asset: str) -> dict:
    mats = [m for m in result.asset_materializations_for_node(asset)]
    return {k: v.value for k, v in mats[0].metadata.items()}


def test_materialize_synthetic(tmp_path: Path, synthetic_video_ds: Path) -> None:
    cfg = _config(tmp_path, synthetic_video_ds)
    with dg.instance_for_test() as instance:
        result = _materialize(cfg, instance)
        assert result.success
        raw, canon = _meta(result, "raw_episodes"), _meta(result, "canonical_episodes")
        checks = result.get_asset_check_evaluations()
    assert raw["episodes"] == 3 and raw["frames"] == 135 and "seconds" in raw
    assert "| episode_id |" in raw["preview"]
    assert canon["kept"] == 2 and canon["rejected"] == 1 and canon["frames"] == 90
    assert canon["rejected_by_reason"] == {"black_segment": 1}
    assert "| episode_id |" in canon["preview"]
    assert {c.check_name for c in checks} == set(CHECK_NAMES)
    assert all(c.passed for c in checks)
    root = DataRoot(tmp_path / "data")
    assert pl.read_parquet(root.raw_index(PARTITION)).height == 3
    assert pl.read_parquet(root.canonical_episodes(PARTITION)).height == 3
    assert not root.raw_dataset_dir(PARTITION).exists()  # v3.0 is used in place


def test_rerun_is_byte_identical_and_failure_keeps_previous(
        tmp_path: Path, synthetic_video_ds: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    ds = copy_ds(synthetic_video_ds, tmp_path / "ds")
    cfg = _config(tmp_path, ds)
    root = DataRoot(tmp_path / "data")
    with dg.instance_for_test() as instance:
        assert _materialize(cfg, instance).success
        first = root.canonical_frames(PARTITION).read_bytes()
        assert _materialize(cfg, instance).success
        assert root.canonical_frames(PARTITION).read_bytes() == first

        from finevla_pipeline.canonical import pipeline

        def boom(*a, **k):
            raise RuntimeError("killed mid-run")

        monkeypatch.setattr(pipeline, "canonicalize_source", boom)
        assert not _materialize(cfg, instance).success
    assert root.canonical_frames(PARTITION).read_bytes() == first
    assert not [p for p in root.canonical_dir(PARTITION).parent.iterdir() if p.name.startswith(".")]


def test_unreadable_source_fails_naming_file(tmp_path: Path) -> None:
    cfg = _config(tmp_path, tmp_path / "missing_dataset")
    with dg.instance_for_test() as instance:
        result = dg.materialize(ASSETS[:1], partition_key=PARTITION, instance=instance,
                                resources={"finevla": FineVLAResource(config_path=str(cfg))},
                                raise_on_error=False)
    assert not result.success
    failure = result.get_step_failure_events()[0]
    assert "missing_dataset" in failure.step_failure_data.error.cause.message or \
        "missing_dataset" in failure.step_failure_data.error.message


@pytest.mark.slow
def test_cli_materialize_g1(tmp_path: Path) -> None:
    g1 = need_g1()
    home = tmp_path / "dagster_home"
    home.mkdir()
    (home / "dagster.yaml").write_text("telemetry:\n  enabled: false\n")
    cfg = write_config(tmp_path / "finevla.yaml", tmp_path / "data", [{
        "name": "g1", "format": "lerobot", "path": str(g1), "preset": "g1_inspire_26"}])
    env = {**os.environ, "DAGSTER_HOME": str(home), "FINEVLA_CONFIG": str(cfg),
           "HF_HUB_OFFLINE": "1"}
    dagster = Path(sys.executable).parent / "dagster"
    for asset in ("raw_episodes", "canonical_episodes"):
        res = subprocess.run([str(dagster), "asset", "materialize", "-m",
                              "finevla_pipeline.definitions", "--select", asset,
                              "--partition", "g1"], cwd=REPO, env=env, capture_output=True,
                             text=True, timeout=600, check=False)
        assert res.returncode == 0, res.stderr[-3000:]
        assert "RUN_SUCCESS" in res.stderr + res.stdout
    root = DataRoot(tmp_path / "data")
    assert (root.raw_dataset_dir("g1") / "meta" / "info.json").is_file()  # converted copy
    eps = pl.read_parquet(root.canonical_episodes("g1"))
    assert eps.height == 12 and eps["kept"].all()
    assert pl.read_parquet(root.canonical_frames("g1")).height == 3649
    assert "Asset check 'episodes_complete' on 'canonical_episodes' passed" in res.stderr


def _canonical_bytes(root: DataRoot) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in root.canonical_dir(PARTITION).iterdir()}


def test_all_rejected_partition_fails_and_keeps_the_good_output(
        tmp_path: Path, synthetic_video_ds: Path) -> None:
    ds = copy_ds(synthetic_video_ds, tmp_path / "ds")
    cfg = _config(tmp_path, ds)
    root = DataRoot(tmp_path / "data")
    with dg.instance_for_test() as instance:
        assert _materialize(cfg, instance).success
        good = _canonical_bytes(root)
        for mp4 in (ds / "videos").rglob("*.mp4"):
            mp4.unlink()  # every episode: video_missing
        result = _materialize(cfg, instance)
    assert not result.success
    err = result.get_step_failure_events()[0].step_failure_data.error
    assert "all 3 episodes rejected" in err.message and "video_missing" in err.message
    assert "previous output is kept" in err.message
    assert _canonical_bytes(root) == good
    assert not [p for p in root.canonical_dir(PARTITION).parent.iterdir()
                if p.name.startswith(".")]


def test_a_failing_check_fails_before_the_swap(tmp_path: Path, synthetic_video_ds: Path,
                                               monkeypatch: pytest.MonkeyPatch) -> None:
    from finevla_pipeline.canonical import checks

    cfg = _config(tmp_path, copy_ds(synthetic_video_ds, tmp_path / "ds"))
    root = DataRoot(tmp_path / "data")
    with dg.instance_for_test() as instance:
        assert _materialize(cfg, instance).success
        good = _canonical_bytes(root)
        monkeypatch.setattr(checks, "frames_ordered",  # a check double that always fails
                            lambda episodes, frames: (False, {"bad_episodes": ["g1/0"]}))
        result = _materialize(cfg, instance)
    assert not result.success
    err = result.get_step_failure_events()[0].step_failure_data.error
    assert "frames_ordered failed" in err.message and "nothing written" in err.message
    assert _canonical_bytes(root) == good


def test_one_bad_source_fails_only_its_partition(tmp_path: Path,
                                                 synthetic_video_ds: Path) -> None:
    good = {"name": "sim", "format": "lerobot", "path": str(synthetic_video_ds),
            "field_map": field_map_yaml(default_field_map()),
            "thresholds": {"min_seconds": 1.0}}
    bad = {"name": PARTITION, "format": "lerobot", "path": str(synthetic_video_ds),
           "preset": "g1_inspire_2"}  # a typo
    cfg = write_config(tmp_path / "finevla.yaml", tmp_path / "data", [good, bad])
    res = subprocess.run(
        [sys.executable, "-c", ("import dagster as dg;"
                                "from finevla_pipeline.definitions import defs;"
                                "print(sorted(defs.resolve_assets_def(dg.AssetKey("
                                "'raw_episodes')).partitions_def.get_partition_keys()))")],
        env={**os.environ, "FINEVLA_CONFIG": str(cfg)}, capture_output=True, text=True,
        timeout=300, check=False)
    assert res.returncode == 0, res.stderr[-2000:]
    assert "'g1'" in res.stdout and "'sim'" in res.stdout  # the code location loads
    res_kw = {"finevla": FineVLAResource(config_path=str(cfg))}
    with dg.instance_for_test() as instance:
        ok = dg.materialize(ASSETS, partition_key="sim", instance=instance,
                            resources=res_kw, raise_on_error=False)
        broken = dg.materialize(ASSETS, partition_key=PARTITION, instance=instance,
                                resources=res_kw, raise_on_error=False)
    assert ok.success and not broken.success
    err = broken.get_step_failure_events()[0].step_failure_data.error
    text = err.message + (err.cause.message if err.cause else "")
    assert f"source '{PARTITION}'" in text and "unknown preset 'g1_inspire_2'" in text
