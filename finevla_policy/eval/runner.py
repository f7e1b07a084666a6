"""Trial plans and the process pool that runs them.

Paired scenes: every variant of a task runs episode ``e`` from the same scene seed, so the
variants of a pair differ only in the instruction. Trials are deterministic per seed (the
env reset and the policy's sampling seed come from the scene seed), so a result does not
depend on which worker ran it; rows come back sorted by trial id.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context

import polars as pl

from finevla_policy.eval.protocol import EnvAdapter, EvalConfig, Policy, TrialResult, TrialSpec
from finevla_policy.sim.tasks import TASKS, get_task

EVAL_SEED_OFFSET = 7919  # eval scenes never coincide with the training demos' scenes


def eval_scene_seed(seed: int, task_index: int, episode: int) -> int:
    return (int(seed) + EVAL_SEED_OFFSET) * 100_003 + task_index * 10_007 + episode


def _pair(task) -> tuple[str, str] | None:
    ids = [v.name for v in task.variants if not v.ood]
    return (ids[0], ids[1]) if len(ids) == 2 else None


FgPrompts = Mapping[tuple[str, str], Sequence[str]]


def plan_trials(tasks: Sequence[str], episodes: int, seed: int = 0,
                cfg: EvalConfig | None = None,
                fg_prompts: FgPrompts | None = None) -> list[TrialSpec]:
    """Every (task, scene, variant, mode, guidance) trial, in a fixed order.

    ``fg_prompts``: (env id, variant) -> FG instructions to prompt with (e.g. the source's
    verified FG instructions of that variant: the style the policy was trained on); scene
    ``e`` uses the ``e % n``-th. A variant without any uses the suite's one-line
    ``fg_instruction``."""
    cfg = cfg or EvalConfig()
    out: list[TrialSpec] = []
    order = [t.env_id for t in TASKS]
    for key in tasks:
        task = get_task(key)
        ti = order.index(task.env_id)
        for e in range(episodes):
            s = eval_scene_seed(seed, ti, e)
            for v in task.variants:
                for mode in cfg.modes:
                    text = (_fg_text(task.env_id, v, e, fg_prompts) if mode == "fg"
                            else task.raw_instruction)
                    for g in cfg.guidance:
                        out.append(TrialSpec(task.env_id, v.name, v.factor, v.ood, s, e, mode,
                                             text, float(g), None if v.ood else _pair(task)))
    return out


def _fg_text(env_id: str, variant, episode: int, prompts: FgPrompts | None) -> str:
    texts = list((prompts or {}).get((env_id, variant.name), ()))
    return texts[episode % len(texts)] if texts else variant.fg_instruction


# -- workers -----------------------------------------------------------------------------
_W: dict = {}


def _init_worker(factory: Callable[[], Policy], adapter: EnvAdapter, cfg: EvalConfig) -> None:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:  # the doubles do not need torch
        pass
    _W.update(policy=factory(), adapter=adapter, cfg=cfg, envs={})


def _run_batch(specs: list[TrialSpec]) -> list[TrialResult]:
    from finevla_policy.eval.rollout import policy_cameras, run_trial
    from finevla_policy.sim.envs import make_env

    out = []
    cams = policy_cameras(_W["policy"])
    size = int(getattr(_W["policy"], "image_size", 0) or 128)
    for spec in specs:
        env = _W["envs"].get(spec.task)
        if env is None:  # a camera policy's env renders its cameras, a state-only one none
            env = _W["envs"][spec.task] = make_env(spec.task, cameras=cams, image_size=size)
        try:
            out.append(run_trial(env, _W["policy"], _W["adapter"], spec, _W["cfg"]))
        except Exception as err:  # noqa: BLE001 (a broken trial keeps its row with the reason)
            out.append(TrialResult(spec=spec, steps=0, seconds=0.0, success_end=False,
                                   success_once=False, error=f"{type(err).__name__}: {err}"))
    return out


def _batches(specs: list[TrialSpec], size: int) -> Iterator[list[TrialSpec]]:
    for i in range(0, len(specs), size):
        yield specs[i:i + size]


def run_trials(factory: Callable[[], Policy], adapter: EnvAdapter, specs: list[TrialSpec],
               cfg: EvalConfig, workers: int = 1, progress: bool = True) -> pl.DataFrame:
    """Run ``specs`` (``workers`` processes, at most the cores; 1 = in this process)."""
    from tqdm import tqdm

    workers = max(1, min(workers, os.cpu_count() or 1, len(specs) or 1))
    bar = tqdm(total=len(specs), unit="trial", desc="evaluate", disable=not progress)
    results: list[TrialResult] = []
    batches = list(_batches(specs, 4))
    if workers == 1:
        _init_worker(factory, adapter, cfg)
        try:
            for b in batches:
                results += _run_batch(b)
                bar.update(len(b))
        finally:
            _close_worker()
    else:
        ctx = get_context("spawn")
        with ProcessPoolExecutor(workers, mp_context=ctx, initializer=_init_worker,
                                 initargs=(factory, adapter, cfg)) as pool:
            for res in pool.map(_run_batch, batches):
                results += res
                bar.update(len(res))
    bar.close()
    return trials_frame(results)


def _close_worker() -> None:
    for env in _W.get("envs", {}).values():
        env.close()
    pol = _W.get("policy")
    if hasattr(pol, "close"):
        pol.close()
    _W.clear()


TRIAL_SCHEMA = {
    "trial_id": pl.String, "task": pl.String, "task_name": pl.String, "variant": pl.String,
    "factor": pl.String, "ood": pl.Boolean, "episode": pl.Int64, "scene_seed": pl.Int64,
    "mode": pl.String, "guidance": pl.Float64, "instruction": pl.String,
    "pair": pl.String, "steps": pl.Int64, "seconds": pl.Float64, "success_end": pl.Boolean,
    "success_once": pl.Boolean, "credit": pl.Float64, "critical_done": pl.Boolean,
    "followed": pl.Boolean, "reading": pl.String, "subgoals": pl.String,
    "policy_seconds": pl.Float64, "env_seconds": pl.Float64, "error": pl.String,
}


def trials_frame(results: list[TrialResult]) -> pl.DataFrame:
    """One row per trial (the schema of trials.parquet), sorted by trial id."""
    rows = []
    for r in results:
        s = r.spec
        rows.append({
            "trial_id": s.trial_id, "task": s.task, "task_name": get_task(s.task).name,
            "variant": s.variant, "factor": s.factor, "ood": s.ood, "episode": s.episode,
            "scene_seed": s.scene_seed, "mode": s.mode, "guidance": s.guidance,
            "instruction": s.instruction, "pair": "|".join(s.pair) if s.pair else None,
            "steps": r.steps, "seconds": r.seconds, "success_end": r.success_end,
            "success_once": r.success_once, "credit": r.credit,
            "critical_done": r.critical_done, "followed": r.followed, "reading": r.reading,
            "subgoals": json.dumps([{"name": n, "done": d, "critical": c}
                                    for n, d, c in r.subgoals]),
            "policy_seconds": r.policy_seconds, "env_seconds": r.env_seconds,
            "error": r.error})
    return pl.DataFrame(rows, schema=TRIAL_SCHEMA).sort("trial_id")
