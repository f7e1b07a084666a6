"""Evaluate one checkpoint over the suite and write its folder.

``eval/<ratio>/<head>/``: ``trials.parquet`` (one row per trial), ``summary.json`` (see
:func:`finevla_policy.eval.stats.summarize`), ``factors.png`` (follow rate per factor, FG vs
raw instruction, Wilson 95% intervals) and ``media/`` (a few rollout GIFs + PNG strips).
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from pathlib import Path

import polars as pl

from finevla_policy.eval.protocol import EnvAdapter, EvalConfig, Policy, TrialSpec
from finevla_policy.eval.runner import FgPrompts, plan_trials, run_trials
from finevla_policy.eval.stats import FACTORS, summarize
from finevla_policy.storage import atomic_dir, write_bytes, write_json, write_parquet


def _video_specs(specs: list[TrialSpec], n: int) -> list[TrialSpec]:
    """The first FG trial (plain guidance) of each task variant pair, up to ``n``."""
    seen, out = set(), []
    for s in specs:
        if s.mode == "fg" and s.episode == 0 and s.guidance == 1.0 and s.task not in seen:
            seen.add(s.task)
            out.append(s)
    return out[:n]


def factors_png(summary: dict) -> bytes:
    """Bar chart: follow rate per factor, one bar per (mode, guidance), Wilson intervals."""
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    groups = summary["groups"]
    fig, ax = plt.subplots(figsize=(7, 3.2), dpi=100)
    width = 0.8 / max(1, len(groups))
    for i, g in enumerate(groups):
        xs, ys, err = [], [], [[], []]
        for j, f in enumerate(FACTORS):
            r = g["factors"].get(f, {}).get("followed")
            if r and r["n"]:
                xs.append(j + i * width)
                ys.append(r["rate"])
                # the Wilson bounds can sit a rounding error inside the rate (lo 2.8e-17 at 0)
                err[0].append(max(0.0, r["rate"] - r["lo"]))
                err[1].append(max(0.0, r["hi"] - r["rate"]))
        ax.bar(xs, ys, width, yerr=np.array(err) if xs else None, capsize=3,
               label=f"{g['mode']} instruction, guidance {g['guidance']:g}")
    ax.set_xticks([j + 0.4 - width / 2 for j in range(len(FACTORS))], FACTORS)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("factor followed")
    ax.legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    return buf.getvalue()


def evaluate_checkpoint(factory: Callable[[], Policy], adapter: EnvAdapter,
                        tasks: Sequence[str], episodes: int, cfg: EvalConfig,
                        out_dir: str | Path, *, seed: int = 0, workers: int = 1,
                        videos: int = 2, progress: bool = True,
                        fg_prompts: FgPrompts | None = None,
                        fg_prompt_source: str = "template") -> dict:
    """Run the plan, write the folder (swapped in whole at the end: an interrupted run
    leaves the previous evaluation intact), return the summary (with ``media`` names).
    ``fg_prompts`` (see ``plan_trials``) and ``fg_prompt_source`` (its name, for the
    summary) choose the FG instructions."""
    specs = plan_trials(tasks, episodes, seed, cfg, fg_prompts)
    trials = run_trials(factory, adapter, specs, cfg, workers=workers, progress=progress)
    with atomic_dir(out_dir) as out:
        return _write_folder(factory, adapter, specs, trials, cfg, out, seed, episodes,
                             list(tasks), videos, fg_prompt_source if fg_prompts else "template")


def _write_folder(factory, adapter, specs, trials: pl.DataFrame, cfg: EvalConfig, out: Path,
                  seed: int, episodes: int, tasks: list[str], videos: int,
                  fg_prompt_source: str = "template") -> dict:
    write_parquet(trials, out / "trials.parquet")
    summary = summarize(trials, seed)
    summary.update({"trials": trials.height, "episodes": episodes, "tasks": tasks,
                    "fg_prompts": fg_prompt_source,
                    "eval_config": {"exec_steps": cfg.exec_steps, "max_steps": cfg.max_steps,
                                    "settle_steps": cfg.settle_steps,
                                    "guidance": list(cfg.guidance), "modes": list(cfg.modes)},
                    "seconds": float(trials["seconds"].sum()),
                    "policy_seconds": float(trials["policy_seconds"].sum()),
                    "env_steps": int(trials["steps"].sum())})
    summary["media"] = record_media(factory, adapter, _video_specs(specs, videos), cfg,
                                    out / "media") if videos else []
    write_bytes(factors_png(summary), out / "factors.png")
    write_json(summary, out / "summary.json")
    return summary


def record_media(factory: Callable[[], Policy], adapter: EnvAdapter, specs: list[TrialSpec],
                 cfg: EvalConfig, out_dir: Path) -> list[dict]:
    from finevla_policy.eval.media import record_trial

    if not specs:
        return []
    policy, rows = factory(), []
    try:
        for s in specs:
            res, paths = record_trial(policy, adapter, s, cfg, out_dir)
            rows.append({"trial_id": s.trial_id, "instruction": s.instruction,
                         "followed": res.followed, "success": res.success_end,
                         "gif": paths["gif"].name, "png": paths["png"].name})
    finally:
        if hasattr(policy, "close"):
            policy.close()
    return rows


def load_trials(out_dir: str | Path) -> pl.DataFrame:
    return pl.read_parquet(Path(out_dir) / "trials.parquet")


def policy_factory(path: str | Path, device: str = "cpu") -> Callable[[], Policy]:
    """A picklable factory that loads a checkpoint (``finevla_policy.load_policy``)."""
    from finevla_policy import load_policy

    return functools.partial(load_policy, str(path), device)
