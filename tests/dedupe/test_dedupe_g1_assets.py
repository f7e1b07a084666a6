"""Real G1 recordings end to end, and the three dedupe assets materialized by Dagster
(in process and from the shell) on a temporary data root with canonical fixtures."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import dagster as dg
import numpy as np
import polars as pl
import pytest
from dedupe_synth import g1_canonical, planted

from finevla_pipeline.assets.common import FineVLAResource
from finevla_pipeline.assets.dedupe import dtw_distances, representatives, trajectory_clusters
from finevla_pipeline.config import DTWSpec, Thresholds
from finevla_pipeline.dedupe.consistency import consistency_gate
from finevla_pipeline.dedupe.pipeline import cluster_tasks, compute_task_matrices, read_matrix
from finevla_pipeline.storage import DataRoot, write_parquet

REPO = Path(__file__).resolve().parents[2]


def test_g1_end_to_end(g1_v21: Path) -> None:
    frames, episodes, fm = g1_canonical(g1_v21)
    assert episodes.height == 12 and frames["action.left_arm"].dtype == pl.Array(pl.Float64, 7)
    gated, info = consistency_gate(frames, episodes, fm, Thresholds(), DTWSpec())
    assert info["judged"] == 12 and info["skipped"] is None and info["rejected"] == 0
    assert info["slices"] == ["left_arm", "right_arm", "left_hand", "right_hand"]
    assert gated["consistency_dtw"].null_count() == 0 and info["threshold"] > 0
    mats = compute_task_matrices(frames, gated, fm, DTWSpec())
    assert len(mats) == 1
    M = mats[0].distances
    kept = gated["kept"].sum()
    assert M.shape == (kept, kept) and np.array_equal(M, M.T) and (np.diag(M) == 0).all()
    assert (M[~np.eye(kept, dtype=bool)] > 0).all()
    members, summary = cluster_tasks(mats, gated)
    assert members.height == kept and summary[0]["k"] >= 1
    assert members["is_representative"].sum() >= 1


def _config(tmp_path: Path) -> Path:
    cfg = tmp_path / "finevla.yaml"
    cfg.write_text(
        "data_root: data\nsources:\n"
        f"  - name: g1\n    format: lerobot\n"
        f"    path: {REPO.parent / 'shared/data/real/g1_pick_bottle_v21'}\n"
        "    preset: g1_inspire_26\n"
        "  - name: sim\n    format: lerobot\n    path: unused\n    field_map:\n"
        "      slices:\n"
        "        - {name: arm, kind: eef, state: {start: 0, stop: 7, tag: abs_quat},\n"
        "           action: {start: 0, stop: 7, tag: abs_quat}}\n"
        "        - {name: grip, kind: gripper, state: {start: 7, stop: 8, tag: abs_joint},\n"
        "           action: {start: 7, stop: 8, tag: abs_joint}}\n"
        "dtw:\n  plots_top_tasks: 2\n")
    return cfg


def _write_canonical(root: DataRoot, source: str, frames: pl.DataFrame,
                     episodes: pl.DataFrame) -> None:
    write_parquet(frames, root.canonical_frames(source))
    write_parquet(episodes, root.canonical_episodes(source))


def _fixture_tables(g1_dir: Path) -> tuple[pl.DataFrame, pl.DataFrame]:
    frames, episodes, _ = g1_canonical(g1_dir)
    return frames, episodes


def test_materialize_in_process(tmp_path: Path, dagster_home: Path, g1_v21: Path) -> None:
    cfg = _config(tmp_path)
    root = DataRoot(tmp_path / "data")
    frames, episodes = _fixture_tables(g1_v21)
    _write_canonical(root, "g1", frames, episodes)
    res = dg.materialize([dtw_distances, trajectory_clusters, representatives],
                         resources={"finevla": FineVLAResource(config_path=str(cfg))},
                         partition_key="g1", instance=dg.DagsterInstance.get())
    assert res.success
    files = sorted(root.dtw_dir("g1").glob("*.npz"))
    assert len(files) == 1 and (root.dtw_dir("g1") / "index.parquet").is_file()
    tm = read_matrix(files[0])
    assert tm.task == "Pick up the yellow bottle on the table." and len(tm.episode_ids) == 12
    clusters = pl.read_parquet(root.clusters("g1"))
    reps = pl.read_parquet(root.reps("g1"))
    assert clusters.height == reps.height == 12
    for col in ("episode_id", "task", "cluster", "rank", "medoid_distance", "quality",
                "is_representative", "cluster_size"):
        assert col in reps.columns
    for col in ("dist_to_rep", "rep_distances", "radius", "medoid_distance"):
        assert col in clusters.columns
    pngs = sorted(root.plots_dir("g1").glob("*.png"))
    assert len(pngs) == 1 and pngs[0].read_bytes()[:4] == b"\x89PNG"
    mats = res.asset_materializations_for_node("trajectory_clusters")[0].metadata
    assert "figures" in mats and "k_per_task" in mats
    meta = res.asset_materializations_for_node("representatives")[0].metadata
    assert 0 < meta["reduction_ratio"].value <= 1
    # deterministic: same inputs, byte-identical outputs
    before = {p: p.read_bytes() for p in [*files, root.clusters("g1"), root.reps("g1")]}
    assert dg.materialize([dtw_distances, trajectory_clusters, representatives],
                          resources={"finevla": FineVLAResource(config_path=str(cfg))},
                          partition_key="g1", instance=dg.DagsterInstance.get()).success
    assert all(p.read_bytes() == b for p, b in before.items())


def test_materialize_two_tasks_planted(tmp_path: Path, dagster_home: Path) -> None:
    cfg = _config(tmp_path)
    root = DataRoot(tmp_path / "data")
    frames, episodes, _ = planted(source="sim", per=6, strategies=(0, 1, 2))
    episodes = episodes.with_columns(
        pl.when(pl.col("episode_index") < 9).then(pl.lit("task a")).otherwise(pl.lit("task b"))
        .alias("task"))
    _write_canonical(root, "sim", frames, episodes)
    res = dg.materialize([dtw_distances, trajectory_clusters, representatives],
                         resources={"finevla": FineVLAResource(config_path=str(cfg))},
                         partition_key="sim", instance=dg.DagsterInstance.get())
    assert res.success
    index = pl.read_parquet(root.dtw_dir("sim") / "index.parquet")
    assert index["task"].to_list() == ["task a", "task b"] and index["n_episodes"].sum() == 18
    clusters = pl.read_parquet(root.clusters("sim"))
    assert clusters["cluster"].str.starts_with("task_a-").sum() == 9
    assert len(list(root.plots_dir("sim").glob("*.png"))) == 2


def test_missing_canonical_names_the_file(tmp_path: Path, dagster_home: Path) -> None:
    cfg = _config(tmp_path)
    with pytest.raises(Exception, match=r"frames.parquet: not found; materialize canonical_ep"):
        dg.materialize([dtw_distances],
                       resources={"finevla": FineVLAResource(config_path=str(cfg))},
                       partition_key="g1", instance=dg.DagsterInstance.get())


def test_materialize_from_the_shell(tmp_path: Path, dagster_home: Path, g1_v21: Path) -> None:
    cfg = _config(tmp_path)
    root = DataRoot(tmp_path / "data")
    frames, episodes = _fixture_tables(g1_v21)
    _write_canonical(root, "g1", frames, episodes)
    env = {**os.environ, "FINEVLA_CONFIG": str(cfg), "DAGSTER_HOME": str(dagster_home)}
    cmd = [str(Path(sys.executable).parent / "dagster"), "asset", "materialize", "-m",
           "finevla_pipeline.definitions", "--select",
           "dtw_distances,trajectory_clusters,representatives", "--partition", "g1"]
    p = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=400,
                       check=False)
    assert p.returncode == 0, p.stderr[-3000:]
    assert root.reps("g1").is_file() and pl.read_parquet(root.reps("g1")).height == 12
