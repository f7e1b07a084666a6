"""Measure the signal annotator against the sim suite's ground truth.

Runs scripted ManiSkill demos of every task and variant (``finevla_policy.sim``), turns each
demo's recorded TCP poses and gripper signals into canonical signals (the same transform as
the ``maniskill_panda_eef`` field map: pose xyzw in the base frame, gripper 0 = open) and
compares the kinematic annotator's steps with the demo's ground-truth steps and factors:

- step count within +-1 of the ground-truth step list;
- active arm: every step's actor is the arm the variant uses;
- rotation direction (rotate task): the rotate step's (holding) direction matches cw/ccw;
- approach direction: the last travel before the first successful contact
  (top -> "down", left side -> "right");
- translation direction per step: for each ground-truth motion step with >= 2 cm net TCP
  travel, the dominant axis of the annotator step that overlaps it most.

    .venv/bin/python benchmarks/annotate_signal_accuracy.py --seeds 8 --out report.json
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

from finevla_pipeline.annotate.kinematic import (
    AXES,
    ArmSignals,
    EpisodeSignals,
    KStep,
    annotate_signals,
)

THRESHOLDS = {"step_count_pm1": 0.90, "active_arm": 0.98, "rotation_direction": 0.95,
              "approach_direction": 0.90, "translation_direction": 0.90}
GRIP_OPEN = 0.04
MOTION_STEPS = {"approach", "descend", "lift", "transport", "lower", "retreat", "rotate"}


def demo_signals(demo, fps: float) -> EpisodeSignals:
    """Canonical signals of a recorded demo (poses xyzw; gripper 0 = open, 1 = closed), with
    the commanded TCP targets as the field map's action side would give them."""
    ts = np.arange(demo.length) / fps
    arms = {}
    for i, a in enumerate(demo.arms):
        eef = demo.tcp[:, i, :].astype(np.float64).copy()
        eef[eef[:, 6] < 0, 3:] *= -1  # canonical: w >= 0
        cmd = demo.action[:, i, :7].astype(np.float64).copy()  # the TCP target (action)
        cmd[cmd[:, 6] < 0, 3:] *= -1
        g = 1.0 - np.clip(demo.gripper[:, i] / GRIP_OPEN, 0, 1)
        c = 1.0 - np.clip(demo.action[:, i, 7] / GRIP_OPEN, 0, 1)
        arms[a] = ArmSignals(a, eef=eef, gripper=g, gripper_cmd=c, eef_cmd=cmd)
    target = demo.variant.params.get("target") or demo.object_names[0]
    return EpisodeSignals(f"sim/{demo.seed}", ts, arms, None,
                          {"target": str(target).replace("_", " ")})


def _dominant(d: np.ndarray) -> str:
    i = int(np.argmax(np.abs(d)))
    return AXES[i][0 if d[i] > 0 else 1]


def _overlap(a0: int, a1: int, b0: int, b1: int) -> int:
    return max(0, min(a1, b1) - max(a0, b0))


def score_demo(demo, steps: list[KStep]) -> dict[str, list[bool]]:
    out: dict[str, list[bool]] = defaultdict(list)
    gt = [s for s in demo.steps if s.end > s.start]
    out["step_count_pm1"].append(abs(len(steps) - len(gt)) <= 1)
    arm = demo.strategy.arm if demo.strategy.arm in demo.arms else demo.arms[0]
    out["active_arm"] += [s.actors == (arm,) for s in steps] or [False]
    direction = demo.variant.params.get("direction")
    if direction:
        # the object's turn: a rotation while holding (not the wrist alignment on approach)
        rot = [s for s in steps if s.primitive == "rotate" and s.rotation_axis == "vertical"]
        want = "clockwise" if direction == "cw" else "counterclockwise"
        out["rotation_direction"].append(bool(rot) and rot[0].rotation_direction == want)
    side = demo.variant.params.get("approach", "top")
    want_app = "right" if side == "left" else "down"
    grasps = [i for i, s in enumerate(steps) if s.primitive == "grasp"]
    last = grasps[-1] if grasps else None
    app = steps[last - 1] if last else None
    out["approach_direction"].append(app is not None and app.approach == want_app)
    tcp = demo.tcp[:, demo.arms.index(arm), :3]
    for g in gt:
        if g.name not in MOTION_STEPS:
            continue
        d = tcp[g.end - 1] - tcp[g.start]
        if np.linalg.norm(d) < 0.02:
            continue
        best = max(steps, key=lambda s: _overlap(s.start, s.stop, g.start, g.end), default=None)
        ok = (best is not None and _overlap(best.start, best.stop, g.start, g.end) > 0
              and bool(best.translation) and best.translation[0] == _dominant(d))
        out["translation_direction"].append(ok)
    return out


def run(seeds: int, tasks: list[str] | None) -> dict:
    from finevla_policy.sim.envs import make_env
    from finevla_policy.sim.rollout import run_demo
    from finevla_policy.sim.tasks import TASKS

    totals: dict[str, list[bool]] = defaultdict(list)
    per_task: dict[str, dict[str, list[bool]]] = {}
    misses: list[dict] = []
    t0 = time.perf_counter()
    n = 0
    for task in TASKS:
        if tasks and task.name not in tasks:
            continue
        env = make_env(task.name, seed=0)
        fps = float(env.unwrapped.control_freq)
        per_task[task.name] = defaultdict(list)
        for var in task.variants:
            for seed in range(seeds):
                demo = run_demo(env, var.name, seed)
                steps = annotate_signals(demo_signals(demo, fps))
                n += 1
                for k, v in score_demo(demo, steps).items():
                    totals[k] += v
                    per_task[task.name][k] += v
                    if not all(v):
                        misses.append({"task": task.name, "variant": var.name, "seed": seed,
                                       "metric": k, "gt": [s.name for s in demo.steps],
                                       "got": [s.primitive for s in steps]})
        env.close()
    rate = {k: round(float(np.mean(v)), 4) for k, v in totals.items()}
    return {"demos": n, "seconds": round(time.perf_counter() - t0, 1), "accuracy": rate,
            "counts": {k: len(v) for k, v in totals.items()},
            "per_task": {t: {k: round(float(np.mean(v)), 4) for k, v in m.items()}
                         for t, m in per_task.items()},
            "thresholds": THRESHOLDS,
            "passed": {k: rate.get(k, 0.0) >= v for k, v in THRESHOLDS.items()},
            "misses": misses[:40]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=8, help="demos per variant")
    ap.add_argument("--tasks", nargs="*", default=None, help="task short names (default all)")
    ap.add_argument("--out", type=Path, default=None, help="write the JSON report here")
    args = ap.parse_args(argv)
    rep = run(args.seeds, args.tasks)
    text = json.dumps(rep, indent=2)
    if args.out:
        args.out.write_text(text + "\n")
    print(json.dumps({k: rep[k] for k in ("demos", "seconds", "accuracy", "passed",
                                          "per_task")}, indent=2))
    return 0 if all(rep["passed"].values()) else 1


if __name__ == "__main__":
    sys.exit(main())
