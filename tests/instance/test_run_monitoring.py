"""A run whose worker is SIGKILLed is marked FAILED by the daemon's run monitoring (the
project's dagster.yaml with its MonitoredRunLauncher); a missing DAGSTER_HOME is created."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from finevla_pipeline.instance import dagster_yaml, ensure_dagster_home

REPO = Path(__file__).resolve().parents[2]
SLOW_DEFS = '''
import time
import dagster as dg

@dg.asset
def slow_asset(context) -> None:
    context.log.info("sleeping")
    time.sleep(600)

defs = dg.Definitions(assets=[slow_asset])
'''
RUN = "import dagster as dg, slow_defs; dg.materialize([slow_defs.slow_asset], " \
      "instance=dg.DagsterInstance.get())"


def test_missing_dagster_home_is_created_and_kept(tmp_path: Path) -> None:
    home = ensure_dagster_home(tmp_path / "new" / "dagster_home")
    assert home is not None
    cfg = yaml.safe_load((home / "dagster.yaml").read_text())
    assert cfg["telemetry"] == {"enabled": False}
    assert cfg["run_monitoring"]["enabled"] is True
    assert cfg["run_launcher"]["class"] == "MonitoredRunLauncher"
    (home / "dagster.yaml").write_text("telemetry:\n  enabled: false\n")  # a user's own
    ensure_dagster_home(home)
    assert (home / "dagster.yaml").read_text() == "telemetry:\n  enabled: false\n"


def test_finevla_cli_creates_dagster_home(tmp_path: Path) -> None:
    home = tmp_path / "fresh_home"
    res = subprocess.run([sys.executable, "-m", "finevla_pipeline.cli", "--help"],
                         env={**os.environ, "DAGSTER_HOME": str(home)}, cwd=REPO,
                         capture_output=True, text=True, timeout=120, check=False)
    assert res.returncode == 0, res.stderr
    assert (home / "dagster.yaml").read_text() == dagster_yaml()


def _wait(pred, timeout_s: float, what: str):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        got = pred()
        if got:
            return got
        time.sleep(0.5)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


@pytest.mark.slow
def test_killed_run_is_marked_failed(tmp_path: Path) -> None:
    import dagster as dg

    home = ensure_dagster_home(tmp_path / "dagster_home", poll_interval_seconds=1)
    (tmp_path / "slow_defs.py").write_text(SLOW_DEFS)
    env = {**os.environ, "DAGSTER_HOME": str(home), "PYTHONPATH": str(tmp_path)}
    worker = subprocess.Popen([sys.executable, "-c", RUN], cwd=tmp_path, env=env,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    daemon = None
    try:
        with dg.DagsterInstance.from_config(str(home)) as instance:
            def started():
                runs = instance.get_runs()
                logs = instance.all_logs(runs[0].run_id) if runs else []
                return runs and any("sleeping" in (e.user_message or "") for e in logs)
            _wait(started, 180, "the run to start")
            run_id = instance.get_runs()[0].run_id
            os.kill(worker.pid, signal.SIGKILL)
            worker.wait(timeout=30)
            assert instance.get_run_by_id(run_id).status == dg.DagsterRunStatus.STARTED
            daemon = subprocess.Popen(
                [str(Path(sys.executable).parent / "dagster-daemon"), "run", "-f",
                 str(tmp_path / "slow_defs.py")], cwd=tmp_path, env=env,
                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            _wait(lambda: instance.get_run_by_id(run_id).status == dg.DagsterRunStatus.FAILURE,
                  240, "the daemon to mark the killed run failed")
            msgs = [(e.dagster_event.message if e.dagster_event else "") or e.user_message
                    or "" for e in instance.all_logs(run_id)]
            assert any(f"pid {worker.pid}) is no longer running" in m for m in msgs), msgs[-3:]
    finally:
        for proc in (worker, daemon):
            if proc is not None and proc.poll() is None:
                proc.terminate()
                try:
                    proc.wait(timeout=30)
                except subprocess.TimeoutExpired:
                    proc.kill()
