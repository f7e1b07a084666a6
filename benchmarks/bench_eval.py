"""Closed-loop evaluation throughput against the bare env, measured in the same run.

    .venv/bin/python benchmarks/bench_eval.py [--checkpoint DIR] [--head oft] [--steps 200]

* ``env``: ``env.step`` alone with a fixed action (state only): the env's own rate.
* ``eval``: :func:`finevla_policy.eval.rollout.run_trial` (the real loop: observation,
  field-map adapter, ``predict_chunk`` every ``exec_horizon`` steps, action conversion,
  ``StepLogger``, scoring), same task, same number of steps, settle stop off.
* overhead = (eval seconds per step - env seconds per step) / env seconds per step; the
  target is < 0.5 (policy + logging under half of the env's own time).

Without ``--checkpoint`` the policy is a ``cpu``-preset model with random weights (the same
network and inference cost as a trained one). Single thread, like an eval worker.
Results are printed and written to ``benchmarks/results/bench_eval.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

import numpy as np

from finevla_pipeline.assets.evaluate import sim_adapter
from finevla_pipeline.config import load_preset

TASK = "FineVLA-Color-v1"


def random_policy(head: str, state_dim: int = 29, action_dim: int = 8):
    """A cpu-preset SteerablePolicy with random weights (no checkpoint needed)."""
    from finevla_policy.config import preset
    from finevla_policy.inference import SteerablePolicy
    from finevla_policy.model import SteerableModel
    from finevla_policy.normalize import QuantileNorm

    pcfg, _ = preset("cpu", head, {"state_dim": state_dim, "action_dim": action_dim,
                                   "state_layout": {"proprio": [0, 15], "object": [15, 29]}})
    ones = np.ones(action_dim, np.float32)
    return SteerablePolicy(SteerableModel(pcfg),
                           QuantileNorm(-np.ones(state_dim, np.float32), np.ones(state_dim, np.float32)),
                           QuantileNorm(-ones, ones), {"policy": pcfg.to_dict()})


def bench_env(steps: int) -> float:
    from finevla_policy.eval.sim_io import env_action
    from finevla_policy.sim.envs import make_env

    env = make_env(TASK)
    u = env.unwrapped
    env.reset(seed=0)
    hold = np.r_[u.tcp_pose("main"), 0.04]
    a = env_action(u, hold)
    t0 = time.perf_counter()
    for _ in range(steps):
        env.step(a)
    dt = time.perf_counter() - t0
    env.close()
    return dt / steps


def bench_loop(policy, steps: int) -> dict:
    from finevla_policy.eval import EvalConfig
    from finevla_policy.eval.rollout import run_trial
    from finevla_policy.eval.runner import plan_trials
    from finevla_policy.sim.envs import make_env

    cfg = EvalConfig(max_steps=steps, settle_steps=0, modes=("fg",))
    spec = plan_trials([TASK], 1, cfg=cfg)[0]
    env = make_env(TASK)
    adapter = sim_adapter(load_preset("maniskill_panda_eef"))
    run_trial(env, policy, adapter, spec, EvalConfig(max_steps=8, settle_steps=0))  # warm up
    res = run_trial(env, policy, adapter, spec, cfg)
    env.close()
    return {"steps": res.steps, "s_per_step": res.seconds / res.steps,
            "policy_s_per_step": res.policy_seconds / res.steps}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--checkpoint", default="")
    ap.add_argument("--head", default="oft")
    ap.add_argument("--steps", type=int, default=200)
    args = ap.parse_args()
    import torch

    torch.set_num_threads(1)
    if args.checkpoint:
        from finevla_policy import load_policy

        policy = load_policy(args.checkpoint)
    else:
        policy = random_policy(args.head)
    env_s = bench_env(args.steps)
    loop = bench_loop(policy, args.steps)
    env_s = (env_s + bench_env(args.steps)) / 2  # bracket the loop: load drifts on 2 cores
    overhead = (loop["s_per_step"] - env_s) / env_s
    out = {"task": TASK, "head": args.head, "checkpoint": args.checkpoint or "random cpu preset",
           "exec_horizon": policy.exec_horizon, "env_steps_per_s": round(1 / env_s, 1),
           "eval_steps_per_s": round(1 / loop["s_per_step"], 1),
           "policy_s_per_step": round(loop["policy_s_per_step"], 5),
           "overhead_vs_env": round(overhead, 3), "target_overhead": 0.5,
           "passed": bool(overhead < 0.5)}
    print(json.dumps(out, indent=2))
    res = REPO / "benchmarks" / "results"
    res.mkdir(exist_ok=True)
    (res / "bench_eval.json").write_text(json.dumps(out, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
