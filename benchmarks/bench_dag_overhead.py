"""Orchestration overhead on a small partition: wall time of a run vs its steps' own seconds.

Materializes the per-source stages of a small state-only sim partition (``--episodes`` demos
per variant of the Color task) through the real ``dagster`` CLI into a fresh instance, once
to warm the caches (generated dataset, numba kernels), then measures, in the same session:

- ``finevla_main`` (the code location's default in-process executor), and
- ``finevla_main_multiprocess`` (one process per step, the previous default),

reporting per run the wall time of the CLI command, the sum of the steps' own durations
(STEP_START -> STEP_SUCCESS in the instance's event log) and their ratio (target for the
default: wall <= 1.5 x steps).

    .venv/bin/python benchmarks/bench_dag_overhead.py [--episodes 3] [--workdir DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
DAGSTER = str(Path(sys.executable).with_name("dagster"))


def write_config(work: Path, episodes: int) -> Path:
    cfg = {"data_root": str(work / "data"), "sources": [{
        "name": "bench", "format": "maniskill", "preset": "maniskill_panda_eef",
        "sim": {"tasks": ["FineVLA-Color-v1"], "episodes_per_variant": episodes, "seed": 3,
                "cameras": []}}]}
    path = work / "finevla.yaml"
    path.write_text(yaml.safe_dump(cfg))
    home = work / "data" / "dagster_home"
    home.mkdir(parents=True, exist_ok=True)
    (home / "dagster.yaml").write_text("telemetry:\n  enabled: false\n")
    return path


def run_job(job: str, env: dict[str, str]) -> tuple[float, str]:
    cmd = [DAGSTER, "job", "execute", "-m", "finevla_pipeline.definitions", "-j", job,
           "--tags", json.dumps({"dagster/partition": "bench"})]
    t0 = time.perf_counter()
    p = subprocess.run(cmd, check=False, env=env, capture_output=True, text=True, cwd=ROOT)
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        raise SystemExit(f"{job} failed:\n{p.stdout[-3000:]}\n{p.stderr[-3000:]}")
    return wall, job


def step_seconds(home: Path, job: str) -> tuple[float, int]:
    """Sum of STEP_START -> STEP_SUCCESS durations of the latest run of ``job``."""
    os.environ["DAGSTER_HOME"] = str(home)
    import dagster as dg
    with dg.DagsterInstance.get() as instance:
        run = instance.get_runs(filters=dg.RunsFilter(job_name=job), limit=1)[0]
        starts, total, n = {}, 0.0, 0
        for rec in instance.all_logs(run.run_id):
            ev = rec.dagster_event
            if ev is None:
                continue
            if ev.event_type_value == "STEP_START":
                starts[ev.step_key] = rec.timestamp
            elif ev.event_type_value == "STEP_SUCCESS":
                total += rec.timestamp - starts[ev.step_key]
                n += 1
    return total, n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--workdir", type=Path)
    a = ap.parse_args()
    work = a.workdir or Path(tempfile.mkdtemp(prefix="finevla_dag_bench_"))
    work.mkdir(parents=True, exist_ok=True)
    cfg = write_config(work, a.episodes)
    home = work / "data" / "dagster_home"
    env = {**os.environ, "FINEVLA_CONFIG": str(cfg), "DAGSTER_HOME": str(home),
           "OMP_NUM_THREADS": "1", "HF_HUB_OFFLINE": "1"}
    print(f"warm-up run (generates the sim partition) in {work} ...", flush=True)
    run_job("finevla_main", env)
    rows = []
    for job in ("finevla_main", "finevla_main_multiprocess"):
        wall, _ = run_job(job, env)
        steps, n = step_seconds(home, job)
        rows.append((job, wall, steps, n))
    print(f"\n{'job':<28}{'wall s':>8}{'steps s':>9}{'steps':>7}{'wall/steps':>12}")
    for job, wall, steps, n in rows:
        print(f"{job:<28}{wall:>8.1f}{steps:>9.1f}{n:>7}{wall / max(steps, 1e-9):>12.2f}")
    print(f"\nmultiprocess wall / in-process wall: {rows[1][1] / rows[0][1]:.2f}")


if __name__ == "__main__":
    main()
