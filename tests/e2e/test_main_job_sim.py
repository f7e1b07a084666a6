"""The main job end to end on a small embedded-default (ManiSkill) source, from the shell.

``dagster job execute -j finevla_main`` for one partition: the sim dataset is generated,
canonicalized, deduplicated, drafted by the signal annotator, verified by the sim oracle
reviewer and exported; every stage's output is checked for what it must contain.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import dagster as dg
import polars as pl
import pytest
import yaml

REPO = Path(__file__).resolve().parents[2]


def _vulkan_or_skip() -> None:
    from finevla_policy.sim.vulkan import vulkan_status

    ok, why = vulkan_status()
    if not ok:
        pytest.skip(why)


@pytest.mark.slow
@pytest.mark.sim
def test_finevla_main_on_sim(tmp_path, dagster_home):
    _vulkan_or_skip()
    cfg = tmp_path / "finevla.yaml"
    cfg.write_text(yaml.safe_dump({
        "data_root": str(tmp_path / "data"),
        "sources": [{"name": "sim", "format": "maniskill", "preset": "maniskill_panda_eef",
                     "sim": {"tasks": ["FineVLA-Color-v1", "FineVLA-Rotate-v1"],
                             "episodes_per_variant": 3, "seed": 1, "cameras": []}}],
    }))
    env = {**os.environ, "FINEVLA_CONFIG": str(cfg), "DAGSTER_HOME": str(dagster_home)}
    dagster = str(Path(sys.executable).with_name("dagster"))
    proc = subprocess.run(
        [dagster, "job", "execute", "-m", "finevla_pipeline.definitions", "-j", "finevla_main",
         "--tags", '{"dagster/partition": "sim"}'],
        env=env, cwd=REPO, capture_output=True, text=True, timeout=900, check=False)
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-5000:]
    data = tmp_path / "data"

    index = pl.read_parquet(data / "raw" / "sim" / "index.parquet")
    assert index.height == 12  # 2 tasks x 2 variants x 3
    episodes = pl.read_parquet(data / "canonical" / "sim" / "episodes.parquet")
    assert sorted(episodes["episode_id"]) == sorted(index["episode_id"])
    clusters = pl.read_parquet(data / "clusters" / "sim.parquet")
    assert set(clusters["episode_id"]) == set(episodes.filter(pl.col("kept"))["episode_id"])
    reps = pl.read_parquet(data / "reps" / "sim.parquet").filter(pl.col("is_representative"))
    drafts = pl.read_parquet(data / "drafts" / "sim.parquet")
    assert set(drafts["episode_id"]) == set(reps["episode_id"])
    assert (drafts["status"] == "ok").all()
    steps = json.loads(drafts["steps_json"][0])
    assert next(iter(steps)) == "Step1" and all(isinstance(v, str) and v for v in steps.values())

    verified = pl.read_parquet(data / "verified" / "sim.parquet")
    own = verified.filter(pl.col("provenance") == "verified")
    # every representative is reviewed; members the facts gate refused a representative's
    # label are review items of their own (the sim oracle reviews them too)
    assert set(reps["episode_id"]) <= set(own["episode_id"])
    assert set(own["reviewer"]) == {"sim-oracle"}
    assert set(verified["provenance"]) <= {"verified", "propagated"}
    assert verified["episode_id"].n_unique() == verified.height  # one label per episode

    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    export = data / "export" / "sim" / "lerobot"
    ds = LeRobotDataset("local/sim_fg", root=export)
    assert "fg_instruction" in ds.features and ds.num_episodes == index.height
    labelled = {int(i) for i in verified["episode_index"]}
    ep = next(iter(labelled))
    frame = ds[int(ds.meta.episodes[ep]["dataset_from_index"])]
    assert frame["fg_instruction"] and frame["task"]

    instance = dg.DagsterInstance.get()
    run = instance.get_runs(filters=dg.RunsFilter(job_name="finevla_main"))[0]
    assert run.status == dg.DagsterRunStatus.SUCCESS
