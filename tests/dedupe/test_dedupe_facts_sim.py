"""Acceptance: clusters on a generated sim source follow every variant x retry.

A small ManiSkill source (FineVLA-Color-v1 and FineVLA-Pose-v1, 3 demos per variant, state
only) is generated and taken through ingest, canonical and the three dedupe assets with
``dg.materialize`` against a real ``DagsterInstance``. The DTW of the actions alone cannot
tell which of two cubes at random positions was picked (Color) and reads a retry before a
tilt (Pose); the split by the members' own signal facts must give ARI >= 0.9 against the
ground truth's variant x retry on both tasks, every combination with >= 3 members must have
a representative, and the paper cut without facts (same matrices) must do worse.
Needs SAPIEN with a Vulkan driver (skips without one). About 1-3 minutes on two shared
CPUs, most of it generation.
"""

from __future__ import annotations

from pathlib import Path

import dagster as dg
import polars as pl
import pytest
import yaml
from sklearn.metrics import adjusted_rand_score

from finevla_pipeline.assets.common import FineVLAResource
from finevla_pipeline.assets.dedupe import dtw_distances, representatives, trajectory_clusters
from finevla_pipeline.assets.ingest import canonical_episodes, raw_episodes
from finevla_pipeline.dedupe.cluster import ClusterSpec, cluster_matrix
from finevla_pipeline.dedupe.pipeline import read_matrices
from finevla_pipeline.storage import DataRoot

pytestmark = [pytest.mark.slow, pytest.mark.sim]

SIM = {"tasks": ["FineVLA-Color-v1", "FineVLA-Pose-v1"], "episodes_per_variant": 3,
       "seed": 0, "cameras": []}


def _truth(root: DataRoot) -> dict[str, str]:
    from finevla_policy.sim.recording import read_ground_truth
    gt = read_ground_truth(root.raw_dataset_dir("sim"))
    # a retry is the label or a recorded retry step (a natural failed grasp)
    return {f"sim/{r['episode_index']}":
            f"{r['variant']}|{bool(r['retry']) or 'retry' in (r['step_names'] or [])}"
            for r in gt.iter_rows(named=True)}


def test_fact_split_recovers_variant_x_retry(tmp_path: Path, dagster_home: Path) -> None:
    cfg = tmp_path / "finevla.yaml"
    cfg.write_text(yaml.safe_dump({"data_root": str(tmp_path / "data"), "sources": [
        {"name": "sim", "format": "maniskill", "preset": "maniskill_panda_eef", "sim": SIM}]}))
    res = dg.materialize([raw_episodes, canonical_episodes, dtw_distances, trajectory_clusters,
                          representatives], partition_key="sim",
                         resources={"finevla": FineVLAResource(config_path=str(cfg))},
                         instance=dg.DagsterInstance.get())
    assert res.success
    root = DataRoot(tmp_path / "data")
    truth = _truth(root)
    clusters = pl.read_parquet(root.clusters("sim"))
    assert clusters["facts"].null_count() == 0  # every member's facts were read
    mats = {m.task_id: m for m in read_matrices(root.dtw_dir("sim"))}
    assert len(mats) == 2
    for tid, g in clusters.group_by("task_id"):
        y = [truth[e] for e in g["episode_id"]]
        ari = adjusted_rand_score(y, g["cluster_index"].to_list())
        assert ari >= 0.9, (tid, ari, list(zip(y, g["cluster_index"], g["facts"])))
        covered = {truth[e] for e in g.filter(pl.col("is_representative"))["episode_id"]}
        assert {c for c in set(y) if y.count(c) >= 3} <= covered, tid
        tm = mats[tid[0]]
        yp = [truth[e] for e in tm.episode_ids]
        paper = cluster_matrix(tm.distances, ClusterSpec(cut="paper"))
        assert adjusted_rand_score(yp, paper.labels) < ari, tid
    meta = res.asset_materializations_for_node("trajectory_clusters")[0].metadata
    assert "k_per_task_dtw_only" in meta and meta["split_facts"].value
