#!/usr/bin/env python3
"""Run the main job on the embedded default sources through the real Dagster CLI.

For each source partition given on the command line this calls
``dagster asset materialize -m finevla_pipeline.definitions --select * --partition <src>``
against the instance in ``$DAGSTER_HOME`` (set by the Makefile), then prints where the
outputs are and a short summary of every stage.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import polars as pl

from finevla_pipeline.config import load_config
from finevla_pipeline.storage import DataRoot


def materialize(source: str) -> None:
    dagster = str(Path(sys.executable).with_name("dagster"))
    cmd = [dagster, "asset", "materialize", "-m", "finevla_pipeline.definitions",
           "--select", "*", "--partition", source]
    print(f"\n=== {' '.join(cmd[1:])}", flush=True)
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True)
    print(f"=== {source}: done in {time.perf_counter() - t0:.1f}s", flush=True)


def summarize(root: DataRoot, source: str) -> None:
    rows = []
    for label, path in [("raw index", root.raw_index(source)),
                        ("canonical episodes", root.canonical_episodes(source)),
                        ("clusters", root.clusters(source)),
                        ("representatives", root.reps(source)),
                        ("drafts", root.drafts(source)),
                        ("verified", root.verified(source))]:
        n = pl.scan_parquet(path).select(pl.len()).collect().item() if path.exists() else None
        rows.append((label, n, path))
    print(f"\n{source}:")
    for label, n, path in rows:
        print(f"  {label:<20} {'-' if n is None else n:>6} rows  {path}")


def main(argv: list[str]) -> int:
    if "DAGSTER_HOME" not in os.environ:
        print("run_demo: DAGSTER_HOME is not set (use `make demo`)", file=sys.stderr)
        return 2
    cfg = load_config()
    sources = argv or [s.name for s in cfg.sources]
    for source in sources:
        cfg.source(source)  # clear error for an unknown name
        materialize(source)
    root = DataRoot(cfg.root)
    for source in sources:
        summarize(root, source)
    print(f"\nDagster instance: {os.environ['DAGSTER_HOME']}  (browse it with `make ui`)")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
