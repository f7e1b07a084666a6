"""MCAP -> LeRobot conversion speed, and our bag reader against rosbags on the same bag.

    .venv/bin/python benchmarks/bench_sources.py [--seconds 60] [--fps 30] [--size 640x480]
                                                 [--joint-hz 100] [--repeats 3] [--json out.json]

The bag (written first, not timed, with rosbags' rosbag2 writer and ROS 2 Humble messages):
one ``sensor_msgs/CompressedImage`` JPEG camera at ``--fps`` and ``--size``, joint states,
an EEF pose and joint commands at ``--joint-hz``. Measured in the same run:

- ``decode ours``: every message read and CDR-decoded by ``mcap`` + ``mcap-ros2-support``
  (``finevla_pipeline.sources.mcap_read.iter_decoded``);
- ``decode rosbags``: every message read and deserialized by ``rosbags`` (``AnyReader``);
- ``convert``: ``prepare_mcap`` end to end (read, resample, JPEG decode, LeRobot write with
  h264 video), and its two halves, ``read+resample`` (``bag_episodes``) and the LeRobot
  write of those frames, the write twice: with our encoder thread
  (``finevla_pipeline.sources.video_encode.FrameEncoder``, what the converter uses) and,
  as the peer, with LeRobot's own streaming encoder thread (PIL frame conversion, its
  running image statistics).

Real-time factor = recorded seconds / conversion seconds (target >= 5 on 2 cores).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")
REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

import numpy as np

from finevla_pipeline.config import McapSpec
from finevla_pipeline.sources.mcap import bag_episodes, prepare_mcap
from finevla_pipeline.sources.mcap_read import iter_decoded
from finevla_pipeline.sources.robot_bags import BagSpec, topic_map, write_bag


def _timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


def _cpu_timed(fn):
    """(result, wall s, CPU s of every thread of this process, CPU s of the calling thread)."""
    import resource

    r0, m0, t0 = resource.getrusage(resource.RUSAGE_SELF), time.thread_time(), time.perf_counter()
    out = fn()
    r1, m1, wall = resource.getrusage(resource.RUSAGE_SELF), time.thread_time(), \
        time.perf_counter() - t0
    cpu = (r1.ru_utime + r1.ru_stime) - (r0.ru_utime + r0.ru_stime)
    return out, wall, cpu, m1 - m0


def decode_ours(bag: Path) -> int:
    return sum(1 for _ in iter_decoded(bag))


def decode_rosbags(bag: Path) -> int:
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    n = 0
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
        for conn, _t, raw in reader.messages():
            reader.deserialize(raw, conn.msgtype)
            n += 1
    return n


def convert_halves(bag: Path, spec: McapSpec, out: Path) -> dict:
    """``bag_episodes`` alone, then the LeRobot write of its episodes twice: with our
    encoder thread (``FrameEncoder``, what the converter uses) and with LeRobot's own
    (``lerobot_encoder=True``), each as (wall s, CPU s of all threads)."""
    from finevla_pipeline.sources.writer import Layout, image_size, write_dataset

    eps, t_read = _timed(lambda: list(bag_episodes(bag, spec, bag.name)))

    def layout_of(ep):
        return Layout(fps=int(spec.fps), state_dim=ep.state.shape[1],
                      action_dim=ep.action.shape[1],
                      cameras={c: image_size(v[0]) for c, v in ep.images.items()})
    out_rows = {"read_resample_s": t_read}
    for name, lerobot in (("lerobot_encoder", True), ("ours", False)):
        _, wall, cpu, _ = _cpu_timed(lambda name=name, lerobot=lerobot: write_dataset(
            out / name, eps, layout_of, "bench/halves", "x", "bench", lerobot_encoder=lerobot))
        out_rows |= {f"write_{name}_s": wall, f"write_{name}_cpu_s": cpu}
    return out_rows


def measure(bag: Path, spec: McapSpec, seconds: float, work: Path) -> dict:
    """One repeat: both decoders, the conversion end to end, and its halves."""
    n_ours, t_ours = _timed(lambda: decode_ours(bag))
    n_rb, t_rb = _timed(lambda: decode_rosbags(bag))
    assert n_ours == n_rb, (n_ours, n_rb)
    load0 = os.getloadavg()[0]
    _, t_conv, cpu_conv, cpu_main = _cpu_timed(
        lambda: prepare_mcap(bag.parent, spec, work / "out", "bench/mcap"))
    halves = convert_halves(bag, spec, work / "halves")
    shutil.rmtree(work, ignore_errors=True)
    return {
        "messages": n_ours,
        "decode_ours_s": round(t_ours, 2), "decode_rosbags_s": round(t_rb, 2),
        "decode_ours_msgs_per_s": round(n_ours / t_ours), "decode_rosbags_msgs_per_s":
            round(n_rb / t_rb), "ours_vs_rosbags": round(t_rb / t_ours, 2),
        "convert_s": round(t_conv, 2), "real_time_factor": round(seconds / t_conv, 2),
        **{k: round(v, 2) for k, v in halves.items()},
        "write_cpu_ours_vs_lerobot_encoder": round(
            halves["write_ours_cpu_s"] / halves["write_lerobot_encoder_cpu_s"], 2),
        "convert_cpu_s": round(cpu_conv, 2), "convert_main_thread_cpu_s": round(cpu_main, 2),
        "cpu_s_per_recorded_s": round(cpu_conv / seconds, 3),
        # with the machine to itself, 2 cores run the conversion in at least
        # max(all threads' CPU / 2, the main thread's CPU) seconds
        "real_time_factor_2_idle_cores_bound": round(seconds / max(cpu_conv / 2, cpu_main), 2),
        "load_average_1min": round((load0 + os.getloadavg()[0]) / 2, 1),
    }


def report(i: int, r: dict) -> None:
    print(f"## repeat {i}: 1-min load average {r['load_average_1min']} (mean of before/after "
          "the conversion; other work on the machine slows every wall time)")
    print(f"{'decode ours':<24}{r['decode_ours_s']:>9.2f}  {r['decode_ours_msgs_per_s']} msg/s")
    print(f"{'decode rosbags':<24}{r['decode_rosbags_s']:>9.2f}  "
          f"{r['decode_rosbags_msgs_per_s']} msg/s; ours is {r['ours_vs_rosbags']:.2f}x "
          "rosbags' speed")
    print(f"{'convert (end to end)':<24}{r['convert_s']:>9.2f}  real-time factor "
          f"{r['real_time_factor']:.2f} (target >= 5)")
    print(f"{'  CPU, all threads':<24}{r['convert_cpu_s']:>9.2f}  {r['cpu_s_per_recorded_s']:.3f} "
          f"CPU s per recorded s; main thread {r['convert_main_thread_cpu_s']:.2f} s; bound on 2 "
          f"idle cores: real-time factor <= {r['real_time_factor_2_idle_cores_bound']:.2f}")
    print(f"{'  read + resample':<24}{r['read_resample_s']:>9.2f}")
    for name, label in (("ours", "ours (FrameEncoder)"), ("lerobot_encoder", "LeRobot's encoder")):
        print(f"{'  write, ' + label:<34}{r[f'write_{name}_s']:>7.2f} s wall, "
              f"{r[f'write_{name}_cpu_s']:.2f} s CPU")
    print(f"# write CPU, ours / LeRobot's encoder: {r['write_cpu_ours_vs_lerobot_encoder']:.2f}")


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--fps", type=int, default=30)
    ap.add_argument("--size", default="640x480")
    ap.add_argument("--joint-hz", type=float, default=100.0)
    ap.add_argument("--repeats", type=int, default=1, help="measurements of the same bag")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    w, h = (int(x) for x in args.size.split("x"))
    tmp = Path(tempfile.mkdtemp(prefix="bench_sources."))
    bag, t_bag = _timed(lambda: write_bag(tmp / "bags" / "minute", BagSpec(
        seconds=args.seconds, joint_hz=args.joint_hz, camera_hz=args.fps, image_size=(h, w))))
    size_mb = sum(f.stat().st_size for f in bag.glob("*.mcap")) / 2**20
    print(f"# bag: {args.seconds:.0f} s, camera {w}x{h} JPEG @ {args.fps} Hz, joints @ "
          f"{args.joint_hz:.0f} Hz, {size_mb:.1f} MiB (written in {t_bag:.1f} s, not timed); "
          f"{os.cpu_count()} CPUs")
    spec = McapSpec.model_validate({**topic_map(), "fps": args.fps})
    import lerobot.datasets.lerobot_dataset  # noqa: F401 - imported before timing (~5-40 s)

    runs = []
    for i in range(args.repeats):
        runs.append(measure(bag, spec, args.seconds, tmp / f"run{i}"))
        report(i, runs[-1])
    med = {k: float(np.median([r[k] for r in runs])) for k in runs[0]}
    print(f"# medians over {len(runs)}: real-time factor {med['real_time_factor']:.2f}, CPU "
          f"bound {med['real_time_factor_2_idle_cores_bound']:.2f}, decode ours/rosbags "
          f"{med['ours_vs_rosbags']:.2f}, write CPU ours/LeRobot's encoder "
          f"{med['write_cpu_ours_vs_lerobot_encoder']:.2f}")
    if args.json:
        Path(args.json).write_text(json.dumps({"bag_mib": round(size_mb, 1), "cpus":
                                               os.cpu_count(), "runs": runs, "median": med},
                                              indent=2) + "\n")
    shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
