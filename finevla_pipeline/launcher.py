"""The run launcher of the project's Dagster instance (see :mod:`finevla_pipeline.instance`):
Dagster's default launcher plus a run-worker health check, so the daemon's run monitoring
marks a run whose worker was killed FAILED instead of leaving it STARTED forever."""

from __future__ import annotations

from dagster import DagsterEventType, DefaultRunLauncher
from dagster._core.launcher.base import CheckRunHealthResult, WorkerStatus

from finevla_pipeline.storage import pid_alive


def run_worker_pid(instance, run_id: str) -> int | None:
    """The pid in the run's first engine event that records one (its run worker)."""

    for rec in instance.all_logs(run_id, of_type=DagsterEventType.ENGINE_EVENT):
        data = rec.dagster_event.engine_event_data if rec.dagster_event else None
        pid = (data.metadata or {}).get("pid") if data is not None else None
        if pid is not None:
            return int(getattr(pid, "value", pid))
    return None


class MonitoredRunLauncher(DefaultRunLauncher):
    """Dagster's default launcher plus a run-worker health check (see the module doc)."""

    @property
    def supports_check_run_worker_health(self) -> bool:
        return True

    def check_run_worker_health(self, run) -> CheckRunHealthResult:
        pid = run_worker_pid(self._instance, run.run_id)
        if pid is None:  # no worker has reported yet: the start timeout covers this case
            return CheckRunHealthResult(WorkerStatus.RUNNING, "no run worker pid yet",
                                        transient=True)
        if pid_alive(pid):
            return CheckRunHealthResult(WorkerStatus.RUNNING, run_worker_id=str(pid))
        return CheckRunHealthResult(
            WorkerStatus.FAILED, f"the run worker (pid {pid}) is no longer running: killed "
            "or crashed; outputs are written atomically, so nothing half-written was kept",
            run_worker_id=str(pid))
