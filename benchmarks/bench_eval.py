"""Closed-loop evaluation throughput against the bare env, measured in the same run.

    .venv/bin/python benchmarks/bench_eval.py [--checkpoint DIR] [--head oft] [--steps 200]
        [--rounds 3]
    .venv/bin/python benchmarks/bench_eval.py --solvers     # the flow sampler's trade-off

Each round runs, one after the other on one thread: ``hold`` (``env.step`` with one fixed
action: the arm holds its pose, as the first version of this benchmark measured), the eval
loop (:func:`finevla_policy.eval.rollout.run_trial`: observation, field-map adapter,
``predict_chunk`` every ``exec_horizon`` steps, action conversion, the sim log, scoring;
same task, ``--steps`` steps, settle stop off) and ``replay`` (``env.step`` with the very
actions the loop sent, from the same scene seed: the env's own time in that rollout, the
same physics, contacts and IK). Both the loop and the two env-only runs include the trial's
reset with a rebuilt scene (``reconfigure``, about 0.3 s), which is the env's time. The
load drifts on a shared 2-core machine, so the rounds interleave and the ratios are medians
over rounds.

* ``overhead_vs_env`` = (eval wall s per step - replay wall s per step) / replay wall s per
  step: the target is < 0.5 (policy + logging under half of the env's own time).
  ``overhead_cpu_vs_env``: the same with process CPU time (insensitive to being descheduled);
  ``overhead_vs_env_hold``: against the hold.
* ``chunk_cpu_ms``: one ``predict_chunk`` of the policy alone (CPU ms, mean of 15); for the
  flow head also its peers in the same run: the plain sampler (every evaluation through
  ``FlowHead.velocity``, nothing cached) at 10 Euler steps (the former default), the cached
  sampler at 10 Euler steps, and the default (cached, midpoint rule, ``num_steps`` 3).

``--solvers``: trains the 1-D toy of ``tests/policy/test_flow_fast.py`` (actions ~
N(0.7, 0.3^2), smoke preset, 500 steps) once and samples it with each solver and step count:
mean / std error of 2000 draws against the test's tolerances, and the cpu-preset chunk CPU
time of that setting.

Without ``--checkpoint`` the policy is a ``cpu``-preset model with random weights (the same
network and inference cost as a trained one). Single thread, like an eval worker. Results
are printed and written to ``benchmarks/results/bench_eval_<head>.json`` /
``bench_eval_solvers.json`` with the 1-minute load average.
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


class _Recorder:
    """Wraps an env and keeps every action sent to ``step`` (for the replay baseline)."""

    def __init__(self, env) -> None:
        self.env, self.unwrapped, self.actions, self.seconds = env, env.unwrapped, [], 0.0

    def reset(self, **kw):
        self.actions.clear()
        self.seconds = 0.0
        return self.env.reset(**kw)

    def step(self, action):
        self.actions.append(action)
        t0 = time.perf_counter()
        out = self.env.step(action)
        self.seconds += time.perf_counter() - t0
        return out


def _clocks() -> tuple[float, float]:
    return time.perf_counter(), time.process_time()


def _per_step(t0: tuple[float, float], n: int) -> tuple[float, float]:
    wall, cpu = _clocks()
    return (wall - t0[0]) / n, (cpu - t0[1]) / n


def bench_env(env, actions: list | None, seed: int, steps: int,
              variant: str = "") -> tuple[float, float]:
    """(wall, CPU) seconds per ``env.step``: ``actions`` from ``seed`` (the loop's trial
    ``variant``), else a fixed hold."""
    from finevla_policy.eval.sim_io import env_action
    from finevla_policy.sim.tasks import get_task

    u = env.unwrapped
    task = get_task(TASK)
    u.variant = task.variant(variant) if variant else task.variants[0]
    t0 = _clocks()  # the reset is the env's time in a trial too (a rebuilt scene, as there)
    env.reset(seed=seed, options={"reconfigure": True})
    seq = actions or [env_action(u, np.r_[u.tcp_pose("main"), 0.04])] * steps
    for a in seq:
        env.step(a)
    return _per_step(t0, len(seq))


def bench_loop(env, policy, steps: int) -> dict:
    from finevla_policy.eval import EvalConfig
    from finevla_policy.eval.rollout import run_trial
    from finevla_policy.eval.runner import plan_trials

    cfg = EvalConfig(max_steps=steps, settle_steps=0, modes=("fg",))
    spec = plan_trials([TASK], 1, cfg=cfg)[0]
    adapter = sim_adapter(load_preset("maniskill_panda_eef"))
    t0 = _clocks()
    res = run_trial(env, policy, adapter, spec, cfg)
    wall, cpu = _per_step(t0, res.steps)
    return {"steps": res.steps, "wall": wall, "cpu": cpu, "seed": spec.scene_seed,
            "policy_s_per_step": res.policy_seconds / res.steps,
            "env_in_loop_s_per_step": env.seconds / res.steps,
            "actions": list(env.actions), "instruction": spec.instruction,
            "variant": spec.variant}


def chunk_ms(policy, instruction: str, n: int = 15) -> float:
    """CPU ms of one ``predict_chunk`` (mean of ``n``; CPU time, not wall: a 2-core machine
    shared by many deschedules a 50 ms call several times, which wall time would count)."""
    state = np.zeros(policy.state_dim, np.float32)
    policy.predict_chunk(state, instruction, seed=0)
    t0 = time.process_time()
    for i in range(n):
        policy.predict_chunk(state, instruction, seed=i)
    return round(1000 * (time.process_time() - t0) / n, 2)


def _plain_sample(head, cond, uncond, guidance, generator=None):
    """The flow sampler without the cache: every evaluation through ``velocity``."""
    import torch

    from finevla_policy.heads.flow.modeling_flow import integrate

    b, h = cond.queries.shape[:2]
    x = torch.randn((b, h, head.out.out_features), generator=generator)

    def field(y, t):
        return head.velocity(y, torch.full((b,), t), cond)

    with torch.no_grad():
        return integrate(x, field, head.cfg.num_steps, head.cfg.solver)


def flow_peers(policy, instruction: str) -> dict:
    """predict_chunk ms of the flow head: plain Euler-10, cached Euler-10, the default."""
    import dataclasses
    import types

    head = policy.model.head
    default = head.cfg
    out = {}
    try:
        head.cfg = dataclasses.replace(default, solver="euler", num_steps=10)
        head.sample = types.MethodType(_plain_sample, head)
        out["plain_euler10"] = chunk_ms(policy, instruction)
        del head.sample
        out["cached_euler10"] = chunk_ms(policy, instruction)
    finally:
        head.cfg = default
    out[f"cached_{default.solver}{default.num_steps}"] = chunk_ms(policy, instruction)
    return out


def _round(policy, envs, steps: int) -> dict:
    """One round: hold, the eval loop, the replay of its actions (wall and CPU per step)."""
    hold = bench_env(envs["hold"], None, 0, steps)
    loop = bench_loop(envs["loop"], policy, steps)
    replay = bench_env(envs["replay"], loop["actions"], loop["seed"], steps, loop["variant"])
    r = {"eval_wall": loop["wall"], "eval_cpu": loop["cpu"], "replay_wall": replay[0],
         "replay_cpu": replay[1], "hold_wall": hold[0], "policy_wall": loop["policy_s_per_step"],
         "env_in_loop_wall": loop["env_in_loop_s_per_step"], "instruction": loop["instruction"]}
    r["overhead_wall"] = (loop["wall"] - replay[0]) / replay[0]
    r["overhead_cpu"] = (loop["cpu"] - replay[1]) / replay[1]
    r["overhead_wall_hold"] = (loop["wall"] - hold[0]) / hold[0]
    return r


def measure(policy, head: str, steps: int, rounds: int) -> dict:
    """``rounds`` interleaved rounds (the load drifts on 2 cores); medians of the ratios."""
    from finevla_policy.eval import EvalConfig
    from finevla_policy.eval.rollout import run_trial
    from finevla_policy.eval.runner import plan_trials
    from finevla_policy.sim.envs import make_env

    envs = {"hold": make_env(TASK), "loop": _Recorder(make_env(TASK)), "replay": make_env(TASK)}
    spec = plan_trials([TASK], 1, cfg=EvalConfig(modes=("fg",)))[0]
    adapter = sim_adapter(load_preset("maniskill_panda_eef"))
    run_trial(envs["loop"], policy, adapter, spec, EvalConfig(max_steps=8, settle_steps=0))
    rs = [_round(policy, envs, steps) for _ in range(rounds)]
    for e in envs.values():
        (e.env if isinstance(e, _Recorder) else e).close()

    def med(k: str) -> float:
        return float(np.median([r[k] for r in rs]))

    over = med("overhead_wall")
    out = {"task": TASK, "head": head, "exec_horizon": policy.exec_horizon, "steps": steps,
           "rounds": rounds, "env_replay_steps_per_s": round(1 / med("replay_wall"), 1),
           "env_hold_steps_per_s": round(1 / med("hold_wall"), 1),
           "eval_steps_per_s": round(1 / med("eval_wall"), 1),
           "policy_s_per_step": round(med("policy_wall"), 5),
           "env_step_in_loop_s": round(med("env_in_loop_wall"), 5),
           "env_step_replay_s": round(med("replay_wall"), 5),
           "chunk_cpu_ms": chunk_ms(policy, rs[0]["instruction"]),
           "overhead_vs_env": round(over, 3),
           "overhead_vs_env_rounds": [round(r["overhead_wall"], 3) for r in rs],
           "overhead_cpu_vs_env": round(med("overhead_cpu"), 3),
           "overhead_vs_env_hold": round(med("overhead_wall_hold"), 3),
           "target_overhead": 0.5, "passed": bool(over < 0.5)}
    if head == "flow":
        out["flow_chunk_cpu_ms"] = flow_peers(policy, rs[0]["instruction"])
    return out


def solver_study() -> dict:
    """Accuracy (1-D toy, trained once) and cpu-preset chunk time per solver and steps."""
    import dataclasses
    import tempfile

    from finevla_policy import load_policy
    from finevla_policy.config import preset
    from finevla_policy.data import EpisodeArrays, ManifestRow, TrainingSet
    from finevla_policy.train import train_policy

    rng = np.random.default_rng(3)
    mu, sd, n = 0.7, 0.3, 600
    eps = [EpisodeArrays("toy/0", np.zeros((n, 1), np.float32),
                         rng.normal(mu, sd, (n, 1)).astype(np.float32))]
    ts = TrainingSet(eps, [ManifestRow(0, "move", 1.0)], {}, ["a"], "toy")
    p, t = preset("smoke", "flow", policy={"lang_dropout": 0.0, "chunk_len": 1, "exec_horizon": 1},
                  train={"warmup_steps": 10, "val_fraction": 0.0, "batch_size": 32, "lr": 3e-3,
                         "steps": 500, "checkpoint_every": 500})
    big = random_policy("flow")
    text = "Pick up the red cube and place it in the green zone."
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        train_policy(ts, f"{tmp}/flow", p, t, f"{tmp}/text", progress=False)
        toy = load_policy(f"{tmp}/flow", text_cache_dir=f"{tmp}/text")
        for solver, k in [("euler", 20), ("euler", 10), ("euler", 6), ("euler", 5), ("euler", 3),
                          ("midpoint", 5), ("midpoint", 3), ("midpoint", 2), ("midpoint", 1)]:
            for pol in (toy, big):
                pol.model.head.cfg = dataclasses.replace(pol.model.head.cfg, solver=solver,
                                                         num_steps=k)
            d = toy.predict_chunk(np.zeros((2000, 1), np.float32), ["move"] * 2000, seed=1)
            rows.append({"solver": solver, "steps": k, "evals": k * (2 if solver == "midpoint" else 1),
                         "mean_err": round(float(d.mean()) - mu, 4),
                         "std_err": round(float(d.std()) - sd, 4),
                         "passes_test": bool(abs(d.mean() - mu) < 0.05 and abs(d.std() - sd) < 0.06),
                         "cpu_chunk_cpu_ms": chunk_ms(big, text)})
    return {"target": {"mean": mu, "std": sd, "tol_mean": 0.05, "tol_std": 0.06}, "rows": rows}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--checkpoint", default="")
    ap.add_argument("--head", default="oft")
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--solvers", action="store_true", help="the flow sampler study")
    ap.add_argument("--out", default=str(REPO / "benchmarks" / "results"))
    args = ap.parse_args()
    import torch

    torch.set_num_threads(1)
    res = Path(args.out)
    res.mkdir(parents=True, exist_ok=True)
    if args.solvers:
        out, name = solver_study(), "bench_eval_solvers.json"
    else:
        if args.checkpoint:
            from finevla_policy import load_policy

            policy = load_policy(args.checkpoint)
        else:
            policy = random_policy(args.head)
        out = measure(policy, args.head, args.steps, args.rounds)
        out["checkpoint"] = args.checkpoint or "random cpu preset"
        name = f"bench_eval_{args.head}.json"
    out["load_avg_1m"] = round(os.getloadavg()[0], 2)
    print(json.dumps(out, indent=2))
    (res / name).write_text(json.dumps(out, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
