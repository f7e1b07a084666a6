"""The dedupe stages run on a real Dask cluster through dagster-dask (``dedupe_dask`` job).

Ingest + canonical run in process against a persistent instance; then the CLI executes the
``dedupe_dask`` job for the partition with a local ``distributed`` cluster, and the DTW
matrices, clusters and representatives appear on disk with the run recorded as a success.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import dagster as dg
import numpy as np
import polars as pl
import pytest
import yaml

from finevla_pipeline.sources.synthetic import SyntheticSpec, default_field_map, write_dataset

REPO = Path(__file__).resolve().parents[2]


@pytest.mark.slow
def test_dedupe_job_on_local_dask_cluster(tmp_path, dagster_home, monkeypatch):
    ds = write_dataset(tmp_path / "synth", SyntheticSpec(n_episodes=6, length=40, seed=3))
    cfg = tmp_path / "finevla.yaml"
    cfg.write_text(yaml.safe_dump({
        "data_root": str(tmp_path / "data"),
        "sources": [{"name": "synth", "format": "lerobot", "path": str(ds),
                     "field_map": default_field_map().model_dump(mode="json")}],
    }))
    monkeypatch.setenv("FINEVLA_CONFIG", str(cfg))
    env = {**os.environ, "FINEVLA_CONFIG": str(cfg), "DAGSTER_HOME": str(dagster_home)}
    dagster = str(Path(sys.executable).with_name("dagster"))
    subprocess.run([dagster, "asset", "materialize", "-m", "finevla_pipeline.definitions",
                    "--select", "raw_episodes,canonical_episodes", "--partition", "synth"],
                   env=env, cwd=REPO, check=True, capture_output=True, timeout=600)
    run_cfg = tmp_path / "dask.yaml"
    # dtw_distances asks the scheduler for the worker resource ``dtw`` (one DTW step per node)
    run_cfg.write_text(yaml.safe_dump({"execution": {"config": {"cluster": {"local": {
        "n_workers": 1, "threads_per_worker": 1, "resources": {"dtw": 1}}}}}}))
    proc = subprocess.run(
        [dagster, "job", "execute", "-m", "finevla_pipeline.definitions_scale",
         "-j", "dedupe_dask", "-c", str(run_cfg), "--tags", '{"dagster/partition": "synth"}'],
        env=env, cwd=REPO, capture_output=True, text=True, timeout=300, check=False)
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-4000:]
    data = tmp_path / "data"
    mats = sorted((data / "dtw" / "synth").glob("*.npz"))
    assert mats, "no DTW matrix written"
    with np.load(mats[0], allow_pickle=False) as z:
        d = z[next(k for k in z.files if z[k].ndim == 2)]
    assert d.shape == (6, 6) and np.allclose(d, d.T) and np.all(np.diag(d) == 0)
    reps = pl.read_parquet(data / "reps" / "synth.parquet")
    assert reps.filter(pl.col("is_representative")).height >= 1
    instance = dg.DagsterInstance.get()
    runs = instance.get_runs(filters=dg.RunsFilter(job_name="dedupe_dask"))
    assert runs and runs[0].status == dg.DagsterRunStatus.SUCCESS
    assert runs[0].tags.get("dagster/partition") == "synth"
