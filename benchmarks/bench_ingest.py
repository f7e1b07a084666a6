"""Ingest + canonicalization speed and peak memory; G1 ingest side by side with LeRobot's converter.

    .venv/bin/python benchmarks/bench_ingest.py [--episodes 500] [--length 100] [--g1 PATH]
                                                [--repeats 3] [--only-vs-converter]
                                                [--baseline DIR]

Side by side (issue 13, target ours <= 1.5x the converter): each repeat runs, in fresh
processes and in alternating order, (a) LeRobot's own converter
``python -m lerobot.scripts.convert_dataset_v21_to_v30 --root <copy> --push-to-hub=false`` on a
fresh copy of the G1 source (the copy is not timed) and (b) our whole ingest of the same
source, ``prepare_lerobot`` (hash, checks, copy, conversion) + ``build_index``, into an empty
output directory. Both timings include the interpreter's start and imports, as a user (or a
Dagster step) pays them. The ratio is per repeat (measured back to back on the same,
possibly loaded, machine); the median is the headline. ``--baseline DIR`` adds a third
contender in the same repeats: our ingest as it was in an older checkout (``DIR`` holds its
``finevla_pipeline``, e.g. ``git archive <commit> finevla_pipeline | tar -x -C DIR``).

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
import shutil
import statistics
import subprocess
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


OURS = """
import sys
from finevla_pipeline.sources.lerobot import build_index, prepare_lerobot
p = prepare_lerobot(sys.argv[1], sys.argv[2], "bench/g1")
print(build_index(p.dataset_dir, "g1").height)
"""


def _cpu_children() -> float:
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def _timed_run(cmd: list[str], code: Path = REPO) -> tuple[float, float]:
    """(wall s, CPU s) of one subprocess; the CPU seconds (user + system, the process and
    every descendant it waited for) are what a loaded machine distorts least."""
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "PYTHONPATH": str(code)}
    c0, t0 = _cpu_children(), time.perf_counter()
    # cwd = the code's root: ``python -c`` puts the working directory first on sys.path
    res = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=code, check=False)
    dt, cpu = time.perf_counter() - t0, _cpu_children() - c0
    if res.returncode != 0:
        raise SystemExit(f"{cmd[:3]} failed (exit {res.returncode}):\n{res.stderr[-3000:]}")
    return dt, cpu


def converter_seconds(g1: Path, tmp: Path, r: int) -> tuple[float, float]:
    work = tmp / f"conv{r}" / "g1"
    shutil.copytree(g1, work)  # not timed: the converter works on (and moves) a copy
    dt = _timed_run([sys.executable, "-m", "lerobot.scripts.convert_dataset_v21_to_v30",
                     "--repo-id=bench/g1", f"--root={work}", "--push-to-hub=false"])
    shutil.rmtree(work.parent)
    return dt


def ours_seconds(g1: Path, tmp: Path, r: int, code: Path = REPO) -> tuple[float, float]:
    out = tmp / f"ours{r}" / "dataset"
    dt = _timed_run([sys.executable, "-c", OURS, str(g1), str(out)], code)
    shutil.rmtree(out.parent)
    return dt


def versus_converter(g1: Path, tmp: Path, repeats: int, baseline: Path | None) -> None:
    names = ["converter", "ours"] + (["baseline"] if baseline else [])
    runs = {"converter": converter_seconds, "ours": ours_seconds,
            "baseline": lambda g, t, r: ours_seconds(g, t, r, baseline)}
    rows = []
    for r in range(repeats):
        order = names[r % len(names):] + names[:r % len(names)]  # rotate who goes first
        t = {name: runs[name](g1, tmp, r) for name in order}
        rows.append((r, order[0], t))
        print(f"# repeat {r}: " + ", ".join(f"{n} {t[n][0]:.2f} s wall, {t[n][1]:.2f} s CPU"
                                            for n in names), flush=True)
    head = ["repeat", "first"] + [f"{n} wall / CPU s" for n in names] + [
        f"{n} / converter wall, CPU" for n in names[1:]]
    print("\n| " + " | ".join(head) + " |\n|" + "---|" * len(head))
    for r, first, t in rows:
        cells = [str(r), first] + [f"{t[n][0]:.2f} / {t[n][1]:.2f}" for n in names] + [
            f"{t[n][0] / t['converter'][0]:.2f}, {t[n][1] / t['converter'][1]:.2f}"
            for n in names[1:]]
        print("| " + " | ".join(cells) + " |")
    for n in names[1:]:
        for i, what in ((0, "wall"), (1, "CPU")):
            ratios = [t[n][i] / t["converter"][i] for _, _, t in rows]
            print(f"median {n} / converter, {what}: {statistics.median(ratios):.2f} "
                  f"(min {min(ratios):.2f}, max {max(ratios):.2f}; target for ours <= 1.5)")
    print()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=500)
    ap.add_argument("--length", type=int, default=100)
    ap.add_argument("--g1", type=Path,
                    default=REPO.parent / "shared" / "data" / "real" / "g1_pick_bottle_v21")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--only-vs-converter", action="store_true",
                    help="only the side-by-side G1 runs (no in-process stages)")
    ap.add_argument("--baseline", type=Path, default=None,
                    help="an older checkout's root (holding finevla_pipeline) to time too")
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench_ingest_") as tmp:
        tmp = Path(tmp)
        if (args.g1 / "meta" / "info.json").is_file() and args.repeats > 0:
            versus_converter(args.g1, tmp, args.repeats, args.baseline)
        if args.only_vs_converter:
            return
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
