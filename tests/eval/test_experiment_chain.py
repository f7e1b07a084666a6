"""The CI chain: ``scripts/run_experiment.py`` on the ``smoke`` preset (2 ratios x 2 heads,
one task, one scene) from the shell, every stage a run in a real Dagster instance; then a
second invocation resumes (every stage done already, only the report runs again)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import dagster as dg
import polars as pl
import pytest

pytestmark = [pytest.mark.sim, pytest.mark.slow]
REPO = Path(__file__).resolve().parents[2]
ARGS = ["--preset", "smoke", "--ratios", "raw_only,fg_only", "--heads", "oft,flow",
        "--tasks", "color", "--episodes-per-variant", "3", "--eval-episodes", "1",
        "--workers", "1", "--eval-max-steps", "30"]


def _run(out: Path) -> str:
    env = {**os.environ, "DAGSTER_HOME": str(out / "dagster_home")}
    env.pop("FINEVLA_CONFIG", None)
    res = subprocess.run([sys.executable, "scripts/run_experiment.py", "--out", str(out), *ARGS],
                         cwd=REPO, env=env, capture_output=True, text=True, timeout=1800,
                         check=False)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    return res.stdout


def test_smoke_chain_then_resume(tmp_path):
    out = tmp_path / "exp"
    first = _run(out)
    root = out / "data"
    for r in ("raw_only", "fg_only"):
        for h in ("oft", "flow"):
            t = pl.read_parquet(root / "eval" / r / h / "trials.parquet")
            assert t.height == 4 and (t["error"] == "").all(), (r, h)
    rep = json.loads((root / "report" / "report.json").read_text())
    assert len(rep["table"]["rows"]) == 8 and rep["mixtures"] and rep["data"][0]["verified"]
    inst = dg.DagsterInstance.from_config(str(out / "dagster_home"))
    evals = inst.fetch_materializations(
        dg.AssetRecordsFilter(asset_key=dg.AssetKey("policy_evaluations")), limit=10).records
    assert len(evals) == 4
    assert "ETA" in first
    second = _run(out)
    assert second.count("done already, skipped") == 11  # every stage but the report
    exp = json.loads((root / "experiment.json").read_text())
    assert exp["wall_seconds"] > 0
