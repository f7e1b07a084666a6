"""Ingest + canonicalization speed and peak memory.

    .venv/bin/python benchmarks/bench_ingest.py [--episodes 500] [--length 100] [--g1 PATH]

Datasets: the real G1 recordings (LeRobot v2.1, 12 episodes, AV1 video; ingest includes
the v2.1 -> v3.0 conversion) and a generated v3.0 dataset (no video, ``--episodes`` x
``--length`` frames, written with ``LeRobotDataset.create``; writing it is not timed).
Stages: ``ingest`` = prepare_lerobot + build_index, ``canonical`` = canonicalize_source
(vectors -> canonical -> video gate). Peak memory: tracemalloc peak of Python allocations
per stage, and the process's max RSS (``resource.getrusage``) at the end of each stage.
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from finevla_pipeline.canonical.pipeline import canonicalize_source
from finevla_pipeline.config import Thresholds, load_preset
from finevla_pipeline.sources.lerobot import build_index, prepare_lerobot
from finevla_pipeline.sources.synthetic import (
    SyntheticSpec,
    default_field_map,
    write_dataset,
)


def _measure(fn):
    tracemalloc.start()
    t0 = time.perf_counter()
    out = fn()
    dt = time.perf_counter() - t0
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB -> MiB on Linux
    return out, dt, peak / 2**20, rss


def bench(name: str, src: Path, out: Path, field_map, th: Thresholds) -> list[tuple]:
    rows = []
    (prep, index), dt, peak, rss = _measure(lambda: (
        p := prepare_lerobot(src, out, f"bench/{name}"), build_index(p.dataset_dir, name)))
    n_ep, n_fr = index.height, int(index["length"].sum())
    rows.append((name, "ingest", n_ep, n_fr, dt, peak, rss))
    (frames, episodes), dt, peak, rss = _measure(
        lambda: canonicalize_source(prep.dataset_dir, index, field_map, th, name, progress=False))
    rows.append((name, "canonical", n_ep, n_fr, dt, peak, rss))
    kept = int(episodes["kept"].sum())
    print(f"# {name}: kept {kept}/{episodes.height}, {frames.height} canonical frames")
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=500)
    ap.add_argument("--length", type=int, default=100)
    ap.add_argument("--g1", type=Path,
                    default=REPO.parent / "shared" / "data" / "real" / "g1_pick_bottle_v21")
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench_ingest_") as tmp:
        tmp = Path(tmp)
        if (args.g1 / "meta" / "info.json").is_file():
            rows += bench("g1", args.g1, tmp / "g1" / "dataset", load_preset("g1_inspire_26"),
                          Thresholds())
        else:
            print(f"# G1 data not found at {args.g1}: skipped")
        t0 = time.perf_counter()
        syn = write_dataset(tmp / "synthetic", SyntheticSpec(n_episodes=args.episodes,
                                                             length=args.length))
        print(f"# generated {args.episodes} x {args.length} frames in "
              f"{time.perf_counter() - t0:.1f} s (not timed below)")
        rows += bench(f"synthetic{args.episodes}", syn, tmp / "unused", default_field_map(),
                      Thresholds())
    head = ("dataset", "stage", "episodes", "frames", "seconds", "episodes/s", "frames/s",
            "py peak MiB", "max RSS MiB")
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for name, stage, n_ep, n_fr, dt, peak, rss in rows:
        print(f"| {name} | {stage} | {n_ep} | {n_fr} | {dt:.2f} | {n_ep / dt:.1f} | "
              f"{n_fr / dt:.0f} | {peak:.1f} | {rss:.0f} |")


if __name__ == "__main__":
    main()
