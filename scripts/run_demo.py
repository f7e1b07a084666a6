#!/usr/bin/env python3
"""Run the main job on the embedded default sources through the real Dagster CLI.

For each source partition given on the command line this calls
``dagster asset materialize -m finevla_pipeline.definitions --select <source stages>
--partition <src>`` against the instance in ``$DAGSTER_HOME`` (set by the Makefile). The full
Dagster log goes to ``<data_root>/logs/demo_<source>.log``; the terminal gets one line per
stage as it finishes and, at the end, what was made and where to look.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import polars as pl

from finevla_pipeline.config import load_config
from finevla_pipeline.storage import DataRoot

# the source-partitioned stages, in DAG order (the train/evaluate/bench/report groups have
# other partitions: see docs/training.md and docs/evaluation.md)
STAGES = ("raw_episodes", "canonical_episodes", "dtw_distances", "trajectory_clusters",
          "representatives", "annotation_drafts", "review_queue", "verified_annotations",
          "fg_lerobot_dataset")
STEP = re.compile(r' - (\w+) - (STEP_SUCCESS|STEP_FAILURE) - .*?(?: in ([\d.]+m?s|\d+m[\d.]+s))?\.?$')


def _last_error(lines: list[str]) -> str:
    """The one useful line of a failed run: the last exception message in the log."""
    for ln in reversed(lines):
        s = ln.strip()
        if re.match(r"^[A-Za-z_][\w.]*(Error|Exception|Warning)\b.*:", s) \
                and not s.startswith(("dagster.", "dagster_")):
            return s
    return next((ln.strip() for ln in reversed(lines) if ln.strip()), "no output")


def materialize(source: str, log_path: Path) -> float:
    """One partition through the CLI; prints each stage as it ends. Returns the wall time."""
    dagster = str(Path(sys.executable).with_name("dagster"))
    cmd = [dagster, "asset", "materialize", "-m", "finevla_pipeline.definitions",
           "--select", ",".join(STAGES), "--partition", source]
    print(f"\n{source}: {' '.join(['dagster', *cmd[1:]])}", flush=True)
    print(f"  full log: {log_path}", flush=True)
    log_path.parent.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    tail: list[str] = []
    with log_path.open("w") as log, subprocess.Popen(
            cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, bufsize=1) as p:
        assert p.stdout is not None
        for line in p.stdout:
            log.write(line)
            tail = (tail + [line])[-400:]
            m = STEP.search(line.rstrip())
            if m:
                mark = "ok  " if m.group(2) == "STEP_SUCCESS" else "FAIL"
                print(f"  {mark} {m.group(1):<22} {m.group(3) or ''}", flush=True)
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        print(f"\n{source}: failed after {wall:.0f}s; see {log_path}\n  {_last_error(tail)}",
              file=sys.stderr)
        raise SystemExit(1)
    print(f"  {source}: every stage done in {wall:.0f}s", flush=True)
    return wall


def _read(path: Path) -> pl.DataFrame | None:
    return pl.read_parquet(path) if path.exists() else None


def _n_reps(reps: pl.DataFrame | None) -> int:
    if reps is None:
        return 0
    return int(reps["is_representative"].sum()) if "is_representative" in reps.columns \
        else reps.height


def _counts(df: pl.DataFrame | None, col: str) -> str:
    if df is None or col not in df.columns or df.height == 0:
        return "-"
    c = df.group_by(col).len().sort("len", descending=True)
    return ", ".join(f"{k} {n}" for k, n in c.iter_rows())


def summarize(root: DataRoot, source: str) -> list[str]:
    """The closing summary lines of one source, read from the stage outputs."""
    eps = _read(root.canonical_episodes(source))
    clusters, reps = _read(root.clusters(source)), _read(root.reps(source))
    drafts, verified = _read(root.drafts(source)), _read(root.verified(source))
    out = [f"{source}:"]
    if eps is not None:
        kept = int(eps["kept"].sum())
        out.append(f"  episodes      {eps.height} in, {kept} kept, {eps.height - kept} rejected"
                   + (f" ({_counts(eps.filter(~pl.col('kept')), 'reason_code')})"
                      if kept < eps.height else ""))
    if clusters is not None:
        n_cl = clusters.select(pl.col("cluster").n_unique()).item() if clusters.height else 0
        out.append(f"  clusters      {n_cl} over {clusters['task_id'].n_unique()} tasks; "
                   f"{_n_reps(reps)} representatives")
    if drafts is not None and drafts.height:
        ok = drafts.filter(pl.col("status") == "ok") if "status" in drafts.columns else drafts
        out.append(f"  instructions  raw {ok['raw_words'].mean() or 0:.1f} -> FG "
                   f"{ok['words'].mean() or 0:.1f} words on average ({ok.height} drafts)")
    if verified is not None:
        out.append(f"  review        {_counts(verified, 'decision')}")
        out.append(f"  FG labels     {_counts(verified, 'provenance')}")
    plots = sorted(root.plots_dir(source).glob("*.png")) if root.plots_dir(source).exists() else []
    if plots:
        out.append(f"  plots         {root.plots_dir(source)}/ ({len(plots)} png)")
    return out


def main(argv: list[str]) -> int:
    if "DAGSTER_HOME" not in os.environ:
        print("run_demo: DAGSTER_HOME is not set (use `make demo`)", file=sys.stderr)
        return 2
    cfg = load_config()
    sources = argv or [s.name for s in cfg.sources]
    root = DataRoot(cfg.root)
    walls = {}
    for source in sources:
        cfg.source(source)  # clear error for an unknown name
        walls[source] = materialize(source, Path(cfg.root) / "logs" / f"demo_{source}.log")
    print("\nWhat was made")
    for source in sources:
        print("\n".join(summarize(root, source)))
    print(f"\nOutputs under {cfg.root}; timings {json.dumps({k: round(v) for k, v in walls.items()})} s")
    print("Next: `make ui` (runs, lineage, metadata, plots at http://127.0.0.1:3000), "
          "`.venv/bin/finevla review serve` (the review app)")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
