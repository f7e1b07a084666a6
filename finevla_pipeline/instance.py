"""The project's Dagster instance: ``$DAGSTER_HOME/dagster.yaml`` and run monitoring.

:func:`ensure_dagster_home` creates a missing ``DAGSTER_HOME`` with the project's
``dagster.yaml`` (telemetry off, run monitoring on); ``finevla`` and ``make dagster-home``
call it, and an existing ``dagster.yaml`` is never overwritten.

Run monitoring: Dagster's daemon (``dagster dev`` / ``make ui`` start it) polls the runs in
STARTED state and asks the run launcher whether each run's worker is alive. Dagster's
``DefaultRunLauncher`` cannot tell, so a run whose process was killed stayed STARTED
forever. :class:`finevla_pipeline.launcher.MonitoredRunLauncher` is the default launcher plus that health check: the
pid of the run's worker comes from the run's own first engine event carrying a pid, and a
pid that no longer runs on this machine marks the run FAILED. It is meant for the
single-machine instance this file writes; Kubernetes deployments use the K8s launcher,
which has its own health check.

``python -m finevla_pipeline.instance [DIR]`` creates ``DIR`` (default ``$DAGSTER_HOME``).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

POLL_INTERVAL_S = 30


def dagster_yaml(poll_interval_seconds: int = POLL_INTERVAL_S) -> str:
    """The project's ``dagster.yaml``."""
    return (
        "# written by finevla (finevla_pipeline/instance.py); edit freely, it is not rewritten\n"
        "telemetry:\n  enabled: false\n"
        "run_launcher:\n  module: finevla_pipeline.launcher\n  class: MonitoredRunLauncher\n"
        "run_monitoring:\n  enabled: true\n  start_timeout_seconds: 180\n"
        "  cancel_timeout_seconds: 180\n  max_resume_run_attempts: 0\n"
        f"  poll_interval_seconds: {int(poll_interval_seconds)}\n")


def ensure_dagster_home(path: str | os.PathLike[str] | None = None,
                        poll_interval_seconds: int = POLL_INTERVAL_S) -> Path | None:
    """Create ``path`` (default ``$DAGSTER_HOME``) and its ``dagster.yaml`` when missing.

    Returns the directory, or None when neither ``path`` nor ``$DAGSTER_HOME`` is given."""
    raw = path if path is not None else os.environ.get("DAGSTER_HOME")
    if not raw:
        return None
    home = Path(raw).expanduser().resolve()
    home.mkdir(parents=True, exist_ok=True)
    cfg = home / "dagster.yaml"
    if not cfg.exists():
        from finevla_pipeline.storage import write_bytes

        write_bytes(dagster_yaml(poll_interval_seconds).encode(), cfg)
    return home


def main(argv: list[str]) -> int:
    home = ensure_dagster_home(argv[0] if argv else None)
    if home is None:
        print("usage: python -m finevla_pipeline.instance DIR (or set DAGSTER_HOME)",
              file=sys.stderr)
        return 2
    print(home / "dagster.yaml")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
