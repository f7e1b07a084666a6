"""``finevla run``: the full Dagster log goes to a file, a failure ends with the one line
that says what went wrong; a missing DAGSTER_HOME is created first."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from finevla_pipeline.cli.run import _STEP, failed_steps, useful_line

REPO = Path(__file__).resolve().parents[2]

LOG = """2026-12-15 07:00:00 +0000 - dagster - ERROR - __ASSET_JOB - 1 - STEP_FAILURE - Execution of step "raw_episodes" failed.

dagster._core.errors.DagsterExecutionStepExecutionError: Error occurred while executing op "raw_episodes":

  File "/x/dagster/_core/execution/plan/execute_plan.py", line 246, in dagster_event_sequence_for_step
    yield from check.generator(step_events)
The above exception was caused by the following exception:
finevla_pipeline.sources.lerobot.SourceError: /data/g1/meta/info.json: not found; is /data/g1 a LeRobot dataset?

  File "/x/finevla_pipeline/assets/ingest.py", line 40, in raw_episodes
Error: Materialization failed.
"""


def test_useful_line_is_the_root_cause() -> None:
    assert useful_line(LOG) == ("SourceError: /data/g1/meta/info.json: not found; is /data/g1 "
                                "a LeRobot dataset?")
    assert useful_line("just one line\n") == "just one line"


def test_step_lines_and_the_run_failures_step_list_are_parsed() -> None:
    line = ('2026-12-15 09:46:50 +0000 - dagster - ERROR - __ASSET_JOB - 9c5a - 7252 - '
            'raw_episodes - STEP_FAILURE - Execution of step "raw_episodes" failed.')
    m = _STEP.search(line)
    assert m and m.group(1) == "raw_episodes" and m.group(2) == "STEP_FAILURE"
    ok = line.replace("ERROR", "DEBUG").replace("STEP_FAILURE - Execution of step "
                                                '"raw_episodes" failed.',
                                                'STEP_SUCCESS - Finished execution of step '
                                                '"raw_episodes" in 1.2s.')
    assert _STEP.search(ok).group(2) == "STEP_SUCCESS"
    assert _STEP.search("RUN_START - Started execution of run") is None
    run = ("... - 7252 - RUN_FAILURE - Execution of run for \"__ASSET_JOB\" failed. "
           "Steps failed: ['raw_episodes', 'canonical_episodes'].")
    assert failed_steps(run) == ["raw_episodes", "canonical_episodes"]
    assert failed_steps("RUN_FAILURE - Execution of run failed. An exception was thrown") == []


@pytest.mark.slow
def test_failed_run_prints_the_useful_line_last(tmp_path: Path) -> None:
    cfg = tmp_path / "finevla.yaml"
    cfg.write_text(yaml.safe_dump({"data_root": str(tmp_path / "data"), "sources": [
        {"name": "g1", "format": "lerobot", "path": str(tmp_path / "nope"),
         "preset": "g1_inspire_26"}]}))
    home = tmp_path / "data" / "dagster_home"
    env = {k: v for k, v in os.environ.items() if k != "DAGSTER_HOME"}
    res = subprocess.run([sys.executable, "-m", "finevla_pipeline.cli", "run", "--config",
                          str(cfg), "--partition", "g1", "--select", "raw_episodes"],
                         cwd=REPO, env=env, capture_output=True, text=True, timeout=600,
                         check=False)
    assert res.returncode == 1, res.stdout + res.stderr
    lines = res.stdout.strip().splitlines()
    assert lines[-1].startswith("SourceError: ") and str(tmp_path / "nope") in lines[-1]
    assert "FAIL raw_episodes" in res.stdout and len(lines) <= 4, res.stdout
    assert (home / "dagster.yaml").is_file()
    logs = list((tmp_path / "data" / "logs").glob("run-g1-*.log"))
    assert len(logs) == 1 and "STEP_FAILURE" in logs[0].read_text()
