"""Sim suite speed on this machine: demos per minute and seconds per step.

    .venv/bin/python benchmarks/bench_sim.py [--episodes 1] [--image-size 128] [--tasks color,rotate]

* ``generate``: ``generate_dataset`` end to end (env creation, scripted demos, LeRobot
  writing, ground truth), state only and with one camera (``base_camera``), reported as
  demos per minute.
* ``step``: seconds per control step of ``env.step`` alone (state only, one camera).
Results are printed and written to ``benchmarks/results/bench_sim.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")
REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from finevla_pipeline.config import SimSpec
from finevla_policy.sim.dataset import MANIFEST, generate_dataset


def bench_generate(tasks: list[str], episodes: int, cameras: list[str], size: int) -> dict:
    spec = SimSpec(tasks=tasks, episodes_per_variant=episodes, cameras=cameras, image_size=size)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        out = generate_dataset(spec, Path(tmp) / "ds", progress=False)
        dt = time.perf_counter() - t0
        m = json.loads((out / MANIFEST).read_text())
    return {"cameras": cameras, "demos": m["episodes"], "frames": m["frames"],
            "seconds": round(dt, 2), "demos_per_min": round(60 * m["episodes"] / dt, 1),
            "s_per_frame": round(dt / m["frames"], 4)}


def bench_step(task: str, cameras: list[str], size: int, n: int = 40) -> float:
    from finevla_policy.sim.envs import make_env

    env = make_env(task, seed=0, cameras=cameras, image_size=size)
    try:
        act = env.action_space.sample() * 0
        u = env.unwrapped
        act[:3] = u.tcp_pose()[:3] - [-0.615, 0, 0]
        act[3] = 3.14159
        env.step(act)
        t0 = time.perf_counter()
        for _ in range(n):
            env.step(act)
        return (time.perf_counter() - t0) / n
    finally:
        env.close()


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, default=1, help="episodes per variant")
    ap.add_argument("--tasks", default="color,approach,rotate,stack")
    ap.add_argument("--image-size", type=int, default=128)
    a = ap.parse_args()
    tasks = [t for t in a.tasks.split(",") if t]
    res = {"cpu_count": os.cpu_count(), "load_avg_1m": round(os.getloadavg()[0], 2),
           "image_size": a.image_size,
           "step_s_state": round(bench_step("color", [], a.image_size), 4),
           "step_s_one_camera": round(bench_step("color", ["base_camera"], a.image_size), 4),
           "generate_state": bench_generate(tasks, a.episodes, [], a.image_size),
           "generate_one_camera": bench_generate(tasks, a.episodes, ["base_camera"], a.image_size)}
    print(f"env.step: state only {res['step_s_state']:.4f} s/step, one {a.image_size}px camera "
          f"{res['step_s_one_camera']:.4f} s/step")
    for k in ("generate_state", "generate_one_camera"):
        g = res[k]
        print(f"{k}: {g['demos']} demos, {g['frames']} frames in {g['seconds']} s -> "
              f"{g['demos_per_min']} demos/min ({g['s_per_frame']} s per recorded frame)")
    print(f"(load average {res['load_avg_1m']} on {res['cpu_count']} CPUs)")
    out = REPO / "benchmarks" / "results" / "bench_sim.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
