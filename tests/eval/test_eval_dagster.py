"""Evaluation of a real smoke checkpoint end to end from the shell: ``dagster asset
materialize`` of policy_evaluations (one ratio x head partition), then pipeline_report."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import polars as pl
import pytest
from smoke_checkpoint import train_smoke_checkpoint

from finevla_pipeline.assets.evaluate import sim_adapter
from finevla_pipeline.config import load_preset

pytestmark = [pytest.mark.sim, pytest.mark.slow]
REPO = Path(__file__).resolve().parents[2]
RUN_CONFIG = {"ops": {"policy_evaluations": {"config": {
    "episodes": 1, "tasks": ["color"], "max_steps": 24, "videos": 1, "workers": 1}}}}


def _config(root: Path, extra: str = "") -> Path:
    p = root / "finevla.yaml"
    p.write_text(f"data_root: {root / 'data'}\nsources:\n  - name: sim\n    format: maniskill\n"
                 "    preset: maniskill_panda_eef\n    sim: {tasks: [color], "
                 "episodes_per_variant: 2, cameras: []}\n" + extra)
    return p


def _materialize(select: str, env: dict, partition: str | None = None) -> None:
    cmd = [str(Path(sys.executable).parent / "dagster"), "asset", "materialize", "-m",
           "finevla_pipeline.definitions", "--select", select]
    if partition:
        cmd += ["--partition", partition, "--config-json", json.dumps(RUN_CONFIG)]
    res = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=900,
                         check=False)
    assert res.returncode == 0, res.stderr[-4000:]


def test_smoke_checkpoint_evaluated_through_dagster(tmp_path, dagster_home):
    cfg = _config(tmp_path)
    ckpt = tmp_path / "data" / "policies" / "1:1" / "oft"
    train_smoke_checkpoint(ckpt, sim_adapter(load_preset("maniskill_panda_eef")))
    env = {**os.environ, "FINEVLA_CONFIG": str(cfg), "DAGSTER_HOME": str(dagster_home)}
    _materialize("policy_evaluations", env, partition="oft|1:1")
    out = tmp_path / "data" / "eval" / "1:1" / "oft"
    t = pl.read_parquet(out / "trials.parquet")
    assert t.height == 4 and (t["error"] == "").all()  # 2 variants x fg/raw, 1 scene
    assert set(t["mode"]) == {"fg", "raw"} and (t["steps"] == 24).all()
    s = json.loads((out / "summary.json").read_text())
    assert {g["mode"] for g in s["groups"]} == {"fg", "raw"}
    assert (out / "media" / s["media"][0]["gif"]).stat().st_size > 1000
    _materialize("pipeline_report", env)
    html = (tmp_path / "data" / "report" / "index.html").read_text()
    assert "1:1 / oft" in html and "No policy evaluations materialized" not in html


def test_every_trainer_seed_is_evaluated_on_the_same_scenes(tmp_path, dagster_home):
    # train.seeds [0, 4]: both checkpoints of the partition are evaluated, on the same
    # scenes, into eval/<ratio>/<head>/ and eval/<ratio>/seeds/4/<head>/; the report has
    # the training-run table
    cfg = _config(tmp_path, "train: {seeds: [0, 4]}\n")
    adapter = sim_adapter(load_preset("maniskill_panda_eef"))
    pol = tmp_path / "data" / "policies" / "1:1"
    train_smoke_checkpoint(pol / "oft", adapter)
    env = {**os.environ, "FINEVLA_CONFIG": str(cfg), "DAGSTER_HOME": str(dagster_home)}
    cmd = [str(Path(sys.executable).parent / "dagster"), "asset", "materialize", "-m",
           "finevla_pipeline.definitions", "--select", "policy_evaluations", "--partition",
           "oft|1:1", "--config-json", json.dumps(RUN_CONFIG)]
    res = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=900,
                         check=False)
    assert res.returncode != 0 and "no checkpoint of trainer seed 4" in res.stderr
    train_smoke_checkpoint(pol / "seeds" / "4" / "oft", adapter, seed=4)
    _materialize("policy_evaluations", env, partition="oft|1:1")
    ev = tmp_path / "data" / "eval" / "1:1"
    key = ["task", "variant", "episode", "mode", "scene_seed"]
    a, b = (pl.read_parquet(d / "trials.parquet").sort(key) for d in (ev / "oft",
                                                                       ev / "seeds/4/oft"))
    assert a.height == b.height == 4 and a.select(key).equals(b.select(key))
    _materialize("pipeline_report", env)
    rep = json.loads((tmp_path / "data" / "report" / "report.json").read_text())
    (row,) = rep["seed_table"]
    assert row["checkpoint"] == "1:1 / oft" and [c["seed"] for c in row["runs"]] == [0, 4]
