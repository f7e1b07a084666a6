"""Orchestration overhead on a small partition: wall time of a run vs its steps' own seconds.

Materializes the per-source stages of a small state-only sim partition (``--episodes`` demos
per variant of the Color task) through the real ``dagster`` CLI into a fresh instance, once
to warm the caches (generated dataset, numba kernels), then measures, in the same session:

- ``finevla_main`` (the code location's default in-process executor), and
- ``finevla_main_multiprocess`` (one process per step, the previous default),

reporting per run the wall time of the CLI command, the sum of the steps' own durations
(STEP_START -> STEP_SUCCESS in the instance's event log) and their ratio (target for the
default: wall <= 1.5 x steps), the 1-minute load average when it started, and where the
rest went: ``load`` (CLI start -> the run's first event: Python and dagster imports, the
code location, the instance, the plan), ``setup`` (-> the first step: planned events, run
start, resources), ``gaps`` (between steps) and ``tear`` (last step -> exit); then the
fresh-process seconds of ``import dagster`` and of building the Definitions.

    .venv/bin/python benchmarks/bench_dag_overhead.py [--episodes 3] [--repeat 3]
        [--jobs finevla_main,finevla_main_multiprocess] [--workdir DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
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


@dataclass
class Run:
    """One timed CLI run and where its wall time went (seconds)."""

    job: str
    wall: float
    steps: float  # the steps' own seconds: sum of STEP_START -> STEP_SUCCESS
    n_steps: int
    load: float  # CLI start -> the run's first event: imports, code location, instance, plan
    setup: float  # first event -> first STEP_START: planned events, run start, resources
    gaps: float  # between one step's end and the next one's start (in-process: serial)
    teardown: float  # last STEP_SUCCESS -> the CLI's exit
    loadavg: float  # 1-minute load average when the run started

    @property
    def ratio(self) -> float:
        return self.wall / max(self.steps, 1e-9)


def run_job(job: str, env: dict[str, str]) -> tuple[float, float, float]:
    """Run ``job`` through the ``dagster`` CLI: (wall s, start epoch, end epoch)."""
    cmd = [DAGSTER, "job", "execute", "-m", "finevla_pipeline.definitions", "-j", job,
           "--tags", json.dumps({"dagster/partition": "bench"})]
    t_start, t0 = time.time(), time.perf_counter()
    p = subprocess.run(cmd, check=False, env=env, capture_output=True, text=True, cwd=ROOT)
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        raise SystemExit(f"{job} failed:\n{p.stdout[-3000:]}\n{p.stderr[-3000:]}")
    return wall, t_start, t_start + wall


def step_times(home: Path, job: str) -> tuple[list[tuple[float, float]], float]:
    """(start, end) epochs of each step of the latest run of ``job``, and its first event."""
    os.environ["DAGSTER_HOME"] = str(home)
    import dagster as dg
    with dg.DagsterInstance.get() as instance:
        run = instance.get_runs(filters=dg.RunsFilter(job_name=job), limit=1)[0]
        recs = instance.all_logs(run.run_id)
    starts, spans = {}, []
    for rec in recs:
        ev = rec.dagster_event
        if ev is None:
            continue
        if ev.event_type_value == "STEP_START":
            starts[ev.step_key] = rec.timestamp
        elif ev.event_type_value == "STEP_SUCCESS":
            spans.append((starts[ev.step_key], rec.timestamp))
    return sorted(spans), recs[0].timestamp


def uncovered(spans: list[tuple[float, float]]) -> float:
    """Seconds between the first step's start and the last one's end when no step ran."""
    idle, reach = 0.0, spans[0][0]
    for a, b in spans:  # sorted by start
        idle += max(0.0, a - reach)
        reach = max(reach, b)
    return idle


def measure(job: str, env: dict[str, str], home: Path) -> Run:
    loadavg = os.getloadavg()[0]
    wall, t_start, t_end = run_job(job, env)
    spans, first = step_times(home, job)
    steps = sum(b - a for a, b in spans)
    gaps = uncovered(spans)
    return Run(job, wall, steps, len(spans), load=first - t_start, setup=spans[0][0] - first,
               gaps=gaps, teardown=t_end - max(b for _, b in spans), loadavg=loadavg)


def fresh_import_seconds(env: dict[str, str]) -> dict[str, float]:
    """Fresh-process seconds to import dagster, and to build the code location's Definitions
    (the ``load`` phase's share that is Python imports)."""
    build = ("from finevla_pipeline.definitions import build_defs; "
             "build_defs().resolve_job_def('finevla_main')")
    out = {}
    for name, code in (("import dagster", "import dagster"), ("build the Definitions", build)):
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-W", "ignore", "-c", code], env=env, cwd=ROOT,
                       check=True, capture_output=True)
        out[name] = time.perf_counter() - t0
    return out


def report(rows: list[Run], imports: dict[str, float]) -> None:
    print(f"\n{'job':<27}{'load1':>6}{'wall s':>8}{'steps s':>8}{'wall/steps':>11}"
          f"{'load':>7}{'setup':>7}{'gaps':>7}{'tear':>7}")
    for r in rows:
        print(f"{r.job:<27}{r.loadavg:>6.1f}{r.wall:>8.1f}{r.steps:>8.1f}{r.ratio:>11.2f}"
              f"{r.load:>7.1f}{r.setup:>7.1f}{r.gaps:>7.1f}{r.teardown:>7.1f}")
    for job in dict.fromkeys(r.job for r in rows):
        mine = [r.ratio for r in rows if r.job == job]
        print(f"{job}: wall/steps median {statistics.median(mine):.2f} over {len(mine)} runs")
    inproc = [r.wall for r in rows if r.job == "finevla_main"]
    multi = [r.wall for r in rows if r.job == "finevla_main_multiprocess"]
    if inproc and multi:
        print(f"multiprocess wall / in-process wall: "
              f"{statistics.median(multi) / statistics.median(inproc):.2f}")
    print("fresh process: " + ", ".join(f"{k} {v:.1f} s" for k, v in imports.items()))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--repeat", type=int, default=1, help="timed runs of each job")
    ap.add_argument("--jobs", default="finevla_main,finevla_main_multiprocess")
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
    for _ in range(a.repeat):
        for job in a.jobs.split(","):
            rows.append(measure(job, env, home))
            print(f"  {job}: {rows[-1].wall:.1f} s wall, {rows[-1].steps:.1f} s of steps",
                  flush=True)
    report(rows, fresh_import_seconds(env))


if __name__ == "__main__":
    main()
