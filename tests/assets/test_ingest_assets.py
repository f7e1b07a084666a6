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
