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
  travel, the dominant axis of the annotator step that overlaps it most;
- object identity: every step that handles the object (grasp, lift, move/turn while holding,
  place, release) names the ground-truth target;
- state transition: the gripper events (grasp, release, missed grasp) in the ground truth's
  order and kinds, each within 0.5 s of the ground-truth event, and no empty-hand event
  claimed as a grasp or release;
- stacking order (stack task): the draft sets the target down on top of the variant's base
  cube, and no draft of another task claims an "on top of";
- rotation axis: every ground-truth rotation step (rotate, tilt) is described by the
  overlapping annotator step with the ground truth's axis (from ``rotation_axis`` of the
  facts, vertical when absent) and direction;
- oracle approved as written: the sim oracle in the tree (``finevla_pipeline.review.oracle``)
  approves the kinematic draft without a correction (reported, no threshold).

The privileged inputs are the pipeline's: the target is the object the sim's detector saw
lifted and the landmarks are the other objects' start positions (``scene``).

    .venv/bin/python benchmarks/annotate_signal_accuracy.py --seeds 10 --out report.json
    .venv/bin/python benchmarks/annotate_signal_accuracy.py --config finevla.yaml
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
              "approach_direction": 0.90, "translation_direction": 0.90,
              "object_identity": 0.98, "state_transition": 0.95, "stacking_order": 0.95,
              "rotation_axis": 0.95}
EVENT_TOL_S = 0.5
HANDLING = {"grasp", "lift", "move", "rotate", "place", "release"}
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
    target = demo.detected.get("lifted_object")  # what the pipeline names (sim state)
    objects = {"target": str(target).replace("_", " ")} if target else {}
    marks = {o.replace("_", " "): [float(v) for v in pose[:3]]
             for o, pose in demo.scene.get("objects", {}).items() if o != target}
    extra = {"landmarks": marks} if "landmarks" in EpisodeSignals.__dataclass_fields__ else {}
    return EpisodeSignals(f"sim/{demo.seed}", ts, arms, None, objects, **extra)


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


def _gt_target(demo) -> str:
    from finevla_policy.sim.facts import target_of

    return target_of(demo).replace("_", " ")


def _events(steps: list[KStep]) -> list[tuple[str, float]]:
    """The draft's gripper events: grasp / release / missed (a release that did not hold)."""
    out = []
    for s in steps:
        if s.primitive == "grasp" or (s.primitive == "release" and not s.empty):
            kind = "missed" if s.failure == "missed_grasp" else s.primitive
            out.append((kind, s.start_s))
        elif s.primitive in ("open", "close") or s.empty:
            out.append(("empty", s.start_s))
    return out


def score_labels(demo, steps: list[KStep], fps: float) -> dict[str, list[bool]]:
    """Object identity, state transition, stacking order and rotation axis of one demo."""
    out: dict[str, list[bool]] = defaultdict(list)
    target = _gt_target(demo)
    out["object_identity"] += [s.target == target for s in steps
                               if s.primitive in HANDLING and (s.primitive != "move"
                                                               or s.gripper_state == "closed")]
    kind = {"grasp": "grasp", "retry": "missed", "release": "release"}
    gt = [(kind[g.name], g.start / fps) for g in demo.steps if g.name in kind]
    got = _events(steps)
    out["state_transition"].append(len(got) == len(gt) and all(
        a == b and abs(t - u) <= EVENT_TOL_S for (a, t), (b, u) in zip(got, gt, strict=True)))
    onto = [getattr(s, "onto", None) for s in steps if getattr(s, "onto", None)]
    base = demo.variant.params.get("base")
    if demo.task.name == "stack":
        out["stacking_order"].append(onto == [base.replace("_", " ")])
    else:
        out["stacking_order"].append(not onto)
    from finevla_policy.sim.facts import step_records

    for g, rec in zip(demo.steps, step_records(demo), strict=True):
        tr = rec["facts"]["trajectory_orientation"]
        if g.name not in ("rotate", "tilt"):
            continue
        axis = tr.get("rotation_axis", "vertical")
        want = "clockwise" if "counter" not in tr["rotation_direction"] else "counterclockwise"
        best = max(steps, key=lambda s: _overlap(s.start, s.stop, g.start, g.end), default=None)
        out["rotation_axis"].append(best is not None and best.rotation_axis == axis
                                    and best.rotation_direction == want)
    return out


def _oracle():
    """The sim oracle in the tree: (review_draft, truth_from_row), or None."""
    try:
        from finevla_pipeline.review import oracle
    except ImportError:
        return None
    row = getattr(oracle, "truth_from_row", None) or getattr(oracle, "_truth_from_row", None)
    return (oracle.review_draft, row) if row is not None else None


def oracle_approves(demo, steps: list[KStep], oracle) -> tuple[bool, list[str]]:
    """Approved as written? And the oracle's findings (dimension: message) when not."""
    from finevla_pipeline.annotate.render import skeleton_draft
    from finevla_policy.sim.recording import ground_truth_row

    review, truth_row = oracle
    d = skeleton_draft(f"sim/{demo.seed}", steps)
    j, corr = review(d.steps_json(), d.slots_json(), truth_row(ground_truth_row(demo, "sim",
                                                                             demo.seed)))
    return corr is None, [f"{f.dimension}: {f.message}" for f in j.findings]


def _suite(seeds: int, tasks: list[str] | None):
    """(task, variant, scene seed, strategy or None) of the seed suite: seeds 0..n-1."""
    from finevla_policy.sim.tasks import TASKS

    for task in TASKS:
        if not tasks or task.name in tasks:
            for var in task.variants:
                for seed in range(seeds):
                    yield task, var, seed, None


def _demo_config(config: Path, tasks: list[str] | None):
    """The episodes the config's sim sources generate (scene seeds and strategies as
    ``finevla_policy.sim.dataset`` plans them): the demo's representatives are among them."""
    import yaml

    from finevla_pipeline.config import SimSpec
    from finevla_policy.sim.dataset import plan_episodes
    from finevla_policy.sim.scripted import sample_strategy

    for src in yaml.safe_load(config.read_text()).get("sources") or []:
        if src.get("format") != "maniskill":
            continue
        spec = SimSpec.model_validate(src.get("sim") or {})
        rate = float(spec.options.get("retry_rate", 0.15))
        for plan in plan_episodes(spec):
            if not tasks or plan.task.name in tasks:
                rng = np.random.default_rng(plan.strategy_seed)
                st = sample_strategy(plan.task, plan.variant, rng, retry_rate=rate)
                yield plan.task, plan.variant, plan.scene_seed, st


def run(seeds: int, tasks: list[str] | None, config: Path | None = None) -> dict:
    from finevla_policy.sim.envs import make_env
    from finevla_policy.sim.rollout import run_demo

    oracle = _oracle()
    totals: dict[str, list[bool]] = defaultdict(list)
    per_task: dict[str, dict[str, list[bool]]] = {}
    misses: list[dict] = []
    t0 = time.perf_counter()
    n = 0
    envs: dict[str, object] = {}
    episodes = _demo_config(config, tasks) if config else _suite(seeds, tasks)
    for task, var, seed, st in episodes:
        if task.name not in envs:
            for old in envs.values():
                old.close()
            envs = {task.name: make_env(task.name, seed=0)}
        env = envs[task.name]
        fps = float(env.unwrapped.control_freq)
        demo = run_demo(env, var.name, seed, strategy=st)
        steps = annotate_signals(demo_signals(demo, fps))
        n += 1
        scores = {**score_demo(demo, steps), **score_labels(demo, steps, fps)}
        found: list[str] = []
        if oracle is not None:
            ok, found = oracle_approves(demo, steps, oracle)
            scores["oracle_approved"] = [ok]
        for k, v in scores.items():
            totals[k] += v
            per_task.setdefault(task.name, defaultdict(list))[k] += v
            if not all(v):
                misses.append({"task": task.name, "variant": var.name, "seed": seed,
                               "metric": k, "gt": [s.name for s in demo.steps],
                               "got": [s.primitive for s in steps],
                               **({"oracle": found[:3]} if k == "oracle_approved" else {})})
    for env in envs.values():
        env.close()
    rate = {k: round(float(np.mean(v)), 4) for k, v in totals.items()}
    return {"demos": n, "seconds": round(time.perf_counter() - t0, 1), "accuracy": rate,
            "counts": {k: len(v) for k, v in totals.items()},
            "per_task": {t: {k: round(float(np.mean(v)), 4) for k, v in m.items()}
                         for t, m in per_task.items()},
            "thresholds": THRESHOLDS,
            "passed": {k: rate.get(k, 0.0) >= v for k, v in THRESHOLDS.items()},
            "oracle": "finevla_pipeline.review.oracle" if oracle else None,
            "misses": misses[:60]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=8, help="demos per variant")
    ap.add_argument("--tasks", nargs="*", default=None, help="task short names (default all)")
    ap.add_argument("--out", type=Path, default=None, help="write the JSON report here")
    ap.add_argument("--config", type=Path, default=None,
                    help="instead of the seed suite: every episode this config's sim sources "
                         "generate (e.g. finevla.yaml, the demo)")
    args = ap.parse_args(argv)
    rep = run(args.seeds, args.tasks, args.config)
    text = json.dumps(rep, indent=2)
    if args.out:
        args.out.write_text(text + "\n")
    print(json.dumps({k: rep[k] for k in ("demos", "seconds", "accuracy", "passed",
                                          "per_task")}, indent=2))
    return 0 if all(rep["passed"].values()) else 1


if __name__ == "__main__":
    sys.exit(main())
