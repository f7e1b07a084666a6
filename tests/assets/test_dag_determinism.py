"""Determinism contract (DESIGN.md "Contracts"): the same inputs and the same config give
byte-identical outputs. The DAG from raw ingest to the annotation drafts is materialized
twice, into two separate data roots, on one synthetic LeRobot v3.0 dataset with video, and
every file each run wrote is compared byte for byte (raw index, canonical tables, DTW npz
and index, clusters, representatives, cluster plots, drafts)."""

from __future__ import annotations

from pathlib import Path

import dagster as dg
import polars as pl
import pytest
from ingest_helpers import field_map_yaml, write_config

from finevla_pipeline.assets.annotate import ASSETS as ANNOTATE
from finevla_pipeline.assets.common import FineVLAResource
from finevla_pipeline.assets.dedupe import ASSETS as DEDUPE
from finevla_pipeline.assets.ingest import ASSETS as INGEST
from finevla_pipeline.sources.synthetic import SyntheticSpec, default_field_map, write_dataset
from finevla_pipeline.storage import DataRoot

PARTITION = "g1"  # a partition of the repository's finevla.yaml (partitions load at import)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("determinism") / "ds"
    return write_dataset(out, SyntheticSpec(n_episodes=6, lengths=(40, 44, 48, 40, 52, 46),
                                            video=True, black_episodes=(4,)))


def _run(tmp: Path, dataset: Path) -> DataRoot:
    cfg = write_config(tmp / "finevla.yaml", tmp / "data", [{
        "name": PARTITION, "format": "lerobot", "path": str(dataset),
        "field_map": field_map_yaml(default_field_map()),
        "thresholds": {"min_seconds": 1.0}}])
    with dg.instance_for_test() as instance:
        res = dg.materialize([*INGEST, *DEDUPE, *ANNOTATE], partition_key=PARTITION,
                             instance=instance, raise_on_error=True,
                             resources={"finevla": FineVLAResource(config_path=str(cfg))})
        assert res.success
        for asset in (*INGEST, *DEDUPE, *ANNOTATE):  # metadata on every materialization
            name = asset.key.to_user_string()
            meta = res.asset_materializations_for_node(name)[0].metadata
            assert "seconds" in meta, (name, sorted(meta))
            assert {"preview", "largest_tasks"} & set(meta), (name, sorted(meta))
    return DataRoot(tmp / "data")


def _files(root: DataRoot) -> dict[str, bytes]:
    return {p.relative_to(root.root).as_posix(): p.read_bytes()
            for p in sorted(root.root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory, dataset: Path
         ) -> tuple[dict[str, bytes], dict[str, bytes]]:
    return (_files(_run(tmp_path_factory.mktemp("run_a"), dataset)),
            _files(_run(tmp_path_factory.mktemp("run_b"), dataset)))


DRAFTS = DataRoot(Path(".")).drafts(PARTITION).as_posix()
# drafts/<source>.parquet has a wall-clock "seconds" column (finevla_pipeline/annotate): it
# is compared without that column here, and pinned as a known defect below.
TIMING_COLUMNS = ("seconds",)


def test_two_runs_write_byte_identical_outputs(runs) -> None:
    a, b = runs
    root = DataRoot(Path("."))
    expected = {root.raw_index(PARTITION), root.canonical_frames(PARTITION),
                root.canonical_episodes(PARTITION), root.dtw_dir(PARTITION) / "index.parquet",
                root.clusters(PARTITION), root.reps(PARTITION), root.drafts(PARTITION)}
    expected = {p.as_posix() for p in expected}
    assert expected <= set(a), sorted(expected - set(a))
    assert any(k.startswith(f"dtw/{PARTITION}/") and k.endswith(".npz") for k in a)
    assert any(k.startswith(f"plots/{PARTITION}/") and k.endswith(".png") for k in a)
    assert not [k for k in a if Path(k).name.startswith(".")], "temporary files left behind"
    assert sorted(a) == sorted(b)
    differ = sorted(k for k in a if a[k] != b[k] and k != DRAFTS)
    assert not differ, f"outputs differ between two identical runs: {differ}"


def _drafts(files: dict[str, bytes]) -> pl.DataFrame:
    return pl.read_parquet(files[DRAFTS])


def test_drafts_identical_apart_from_timing(runs) -> None:
    a, b = (_drafts(f) for f in runs)
    assert a.height > 0 and (a["status"] == "ok").all()
    keep = [c for c in a.columns if c not in TIMING_COLUMNS]
    assert a.select(keep).equals(b.select(keep))


def test_drafts_byte_identical(runs) -> None:
    a, b = runs
    assert a[DRAFTS] == b[DRAFTS]
