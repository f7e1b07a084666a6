"""`make ui`'s wrapper: dagster dev comes up on 127.0.0.1 and SIGTERM stops the whole group."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import psutil
import pytest
import yaml

REPO = Path(__file__).resolve().parents[2]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_dagster_dev_starts_and_stops_on_sigterm(tmp_path, dagster_home):
    cfg = tmp_path / "finevla.yaml"
    cfg.write_text(yaml.safe_dump({
        "data_root": str(tmp_path / "data"),
        "sources": [{"name": "g1", "format": "lerobot", "path": str(tmp_path / "none"),
                     "preset": "g1_inspire_26"}],
    }))
    port = _free_port()
    env = {**os.environ, "FINEVLA_CONFIG": str(cfg), "DAGSTER_HOME": str(dagster_home)}
    # start it the way a background shell job would: SIGINT ignored in the parent
    proc = subprocess.Popen(
        [sys.executable, str(REPO / "scripts" / "serve_ui.py"), "--host", "127.0.0.1",
         "--port", str(port)],
        env=env, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN),  # noqa: PLW1509
    )
    try:
        deadline = time.monotonic() + 240
        body = ""
        while time.monotonic() < deadline:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/server_info", timeout=5) as r:
                    body = r.read().decode()
                    break
            except OSError:
                assert proc.poll() is None, proc.stdout.read().decode()[-3000:]
                time.sleep(2)
        assert "dagster_webserver_version" in body
        children = psutil.Process(proc.pid).children(recursive=True)
        assert children, "dagster dev started no processes"
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=60)
        # the wrapper's whole tree (dagster dev, webserver, daemon, code server) is gone
        _gone, alive = psutil.wait_procs(children, timeout=30)
        assert not alive, [p.cmdline() for p in alive]
        with pytest.raises(OSError):
            urllib.request.urlopen(f"http://127.0.0.1:{port}/server_info", timeout=3)
    finally:
        if proc.poll() is None:
            proc.kill()
