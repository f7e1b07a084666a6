"""Closed-loop evaluation asset: ``policy_evaluations``, partitioned like
``policy_checkpoints`` (ratio x head), writing ``eval/<ratio>/<head>/`` (trials.parquet,
summary.json, factors.png, media/) for the primary checkpoint and
``eval/<ratio>/seeds/<k>/<head>/`` for each further trainer seed of ``train.seeds``, all on
the same scenes. The rollouts, scoring and statistics live in
``finevla_policy.eval``; this module only builds the env <-> canonical conversions from the
source's field map (finevla_policy never imports the canonicalizer) and calls it.
"""

# no "from __future__ import annotations": Dagster reads the run-config annotation
import functools
import os

import dagster as dg
import numpy as np

from finevla_pipeline.assets.common import FineVLAResource, timed
from finevla_pipeline.config import Config, FieldMap
from finevla_pipeline.mixtures.ratios import RATIO_KEYS

HEADS = ("oft", "flow")
head_partitions = dg.StaticPartitionsDefinition(list(HEADS))
ratio_head_partitions = dg.MultiPartitionsDefinition(
    {"ratio": dg.StaticPartitionsDefinition(list(RATIO_KEYS)), "head": head_partitions})


# -- env <-> canonical, from the field map (picklable for the process pool) ---------------
def _canonical_state(field_map: FieldMap, raw_state: np.ndarray,
                     env_state: np.ndarray) -> np.ndarray:
    """Recorded observation.state + environment_state -> the policy's state vector: the
    canonical state slices in field-map order, then the object state (as in training)."""
    from finevla_pipeline.canonical.canonicalize import build_transforms

    raw = np.asarray(raw_state, np.float64)[None]
    parts = [t.decode_state(raw[:, t.state_ref.start:t.state_ref.stop])[0]
             for t in build_transforms(field_map) if t.state_ref is not None]
    return np.concatenate(parts + [np.asarray(env_state, np.float64)]).astype(np.float32)


def _recorded_action(field_map: FieldMap, action: np.ndarray, state: np.ndarray
                     ) -> np.ndarray:
    """A canonical action (action slices in field-map order, canonical widths) -> the
    recorded action vector of the source (absolute tags; state is the policy state)."""
    from finevla_pipeline.canonical.canonicalize import build_transforms
    from finevla_pipeline.canonical.pipeline import CANONICAL_WIDTH

    trans = [t for t in build_transforms(field_map) if t.action_ref is not None]
    out = np.zeros(max(t.action_ref.stop for t in trans))
    a, i = np.asarray(action, np.float64), 0
    for t in trans:
        w = CANONICAL_WIDTH.get(t.kind, t.action_ref.stop - t.action_ref.start)
        out[t.action_ref.start:t.action_ref.stop] = t.encode_action(a[None, i:i + w], None)[0]
        i += w
    if i != len(a):
        raise ValueError(f"action width: expected {i} (field map), got {len(a)}")
    return out


def sim_adapter(field_map: FieldMap):
    """The :class:`~finevla_policy.eval.EnvAdapter` of a maniskill source's field map."""
    from finevla_policy.eval import EnvAdapter

    return EnvAdapter(functools.partial(_canonical_state, field_map),
                      functools.partial(_recorded_action, field_map))


# -- run config ---------------------------------------------------------------------------
class EvalRunConfig(dg.Config):
    """Evaluation settings (run config of ``policy_evaluations``; the ``smoke`` CI chain uses
    ``episodes: 1``). ``tasks`` empty: the evaluated source's sim tasks."""

    source: str = ""  # empty: the first maniskill source in train.sources (or all sources)
    tasks: list[str] = []  # noqa: RUF012 (dagster.Config copies defaults)
    episodes: int = 10
    seed: int = 0
    exec_steps: int = 0  # 0: the checkpoint's exec_horizon
    max_steps: int = 0  # 0: the task's max_episode_steps
    settle_steps: int = 10
    guidance: list[float] = [1.0]  # noqa: RUF012
    modes: list[str] = ["fg", "raw"]  # noqa: RUF012
    workers: int = 0  # 0: every core
    videos: int = 2
    # FG prompts: "verified" = the source's verified FG instructions of each variant (the
    # style the policy was trained on; scene e uses the e-th most common), "template" = the
    # suite's one-line description of the variant
    fg_prompts: str = "verified"


def eval_source(cfg: Config, name: str = ""):
    """The maniskill source whose envs and field map the evaluation uses."""
    if name:
        src = cfg.source(name)
    else:
        names = cfg.train.sources or [s.name for s in cfg.sources]
        sims = [cfg.source(n) for n in names if cfg.source(n).format == "maniskill"]
        if not sims:
            raise ValueError(f"{cfg.config_path}: no maniskill source among {names} to "
                             "evaluate in; set the run config's source")
        src = sims[0]
    if src.format != "maniskill":
        raise ValueError(f"{cfg.config_path}: source {src.name!r} is {src.format}, the "
                         "closed-loop evaluation needs a maniskill source")
    return src


def _checkpoint_source(ckpt, cfg: Config) -> str:
    """The (first) source the checkpoint was trained on, when it is a configured one."""
    import json

    name = str(json.loads((ckpt / "config.json").read_text()).get("source") or "")
    name = name.split("+")[0]
    return name if name in [s.name for s in cfg.sources] else ""


def _eval_config(rc: EvalRunConfig):
    from finevla_policy.eval import EvalConfig

    return EvalConfig(exec_steps=rc.exec_steps or None, max_steps=rc.max_steps or None,
                      settle_steps=rc.settle_steps, guidance=tuple(rc.guidance),
                      modes=tuple(rc.modes))


def _tasks(src, rc: EvalRunConfig) -> list[str]:
    from finevla_policy.sim.tasks import select_tasks

    return rc.tasks or [t.env_id for t in select_tasks(list(src.sim.tasks if src.sim else []))]


@dg.asset(partitions_def=ratio_head_partitions, group_name="evaluate",
          deps=["policy_checkpoints"], kinds={"parquet"},
          description="Closed-loop steerability of one checkpoint in the sim suite: paired "
                      "scenes, FG and raw instructions, subgoal credit, factor followed, "
                      "Wilson intervals, S per pair; trials.parquet + summary + videos.")
def policy_evaluations(context: dg.AssetExecutionContext, config: EvalRunConfig,
                       finevla: FineVLAResource) -> dg.MaterializeResult:
    from finevla_pipeline.train_data import check_trainer_seed, replicate_dirs
    from finevla_policy.eval.suite import evaluate_checkpoint, policy_factory

    cfg, root = finevla.config_and_root()
    keys = context.partition_key.keys_by_dimension
    ratio, head = keys["ratio"], keys["head"]
    seeds = cfg.train.trainer_seeds
    ckpts = replicate_dirs(root.root / "policies", ratio, head, seeds)
    outs = dict(replicate_dirs(root.root / "eval", ratio, head, seeds))
    for seed, ckpt in ckpts:
        if not (ckpt / "config.json").is_file():
            raise FileNotFoundError(f"{ckpt}: no checkpoint of trainer seed {seed} (train.seeds "
                                    f"{seeds}); materialize policy_checkpoints partition "
                                    f"{head}|{ratio} first")
        check_trainer_seed(ckpt, seed)
    src = eval_source(cfg, config.source or _checkpoint_source(ckpts[0][1], cfg))
    tasks = _tasks(src, config)
    prompts = _fg_prompts(root.root, ratio, src.name, tasks, config.fg_prompts)
    if config.fg_prompts == "verified" and not prompts:
        context.log.warning(f"no verified FG instructions of {src.name} under "
                            f"{root.root / 'mixtures'}: prompting with the suite's templates")
    summaries = []
    with timed() as t:
        for seed, ckpt in ckpts:  # every seed on the same scenes (config.seed): paired
            s = evaluate_checkpoint(policy_factory(ckpt), sim_adapter(cfg.field_map(src)),
                                    tasks, config.episodes, _eval_config(config),
                                    outs[seed], seed=config.seed, videos=config.videos,
                                    workers=config.workers or os.cpu_count() or 1,
                                    fg_prompts=prompts, fg_prompt_source=config.fg_prompts)
            summaries.append((seed, s))
            context.log.info(f"evaluated {ratio}/{head} seed {seed} -> {outs[seed]}")
    md = _metadata(summaries[0][1], outs[seeds[0]], t["seconds"])
    if len(summaries) > 1:
        md |= {"seeds": ", ".join(str(k) for k, _ in summaries),
               "fg_success_by_seed": dg.MetadataValue.json(
                   {str(k): _fg_success(s) for k, s in summaries})}
    return dg.MaterializeResult(metadata=md)


def _fg_success(summary: dict) -> float | None:
    g = next((g for g in summary["groups"] if g["mode"] == "fg" and g["guidance"] == 1.0),
             None)
    return None if g is None else float(g["id"]["success"]["rate"])


def _fg_prompts(root, ratio: str, source: str, tasks: list[str], mode: str
                ) -> dict[tuple[str, str], list[str]]:
    """(env id, variant) -> the source's verified FG instructions of that variant, most
    common first, read from a mixture's episode table (the checkpoint's own ratio first;
    held-out episodes included, so the OOD variant gets its own). Empty for "template"."""
    import polars as pl

    from finevla_policy.sim.tasks import get_task

    if mode not in ("verified", "template"):
        raise ValueError(f"policy_evaluations config fg_prompts: expected 'verified' or "
                         f"'template', got {mode!r}")
    if mode == "template":
        return {}
    own = root / "mixtures" / ratio / "episodes.parquet"
    table = own if own.is_file() else next(iter(sorted(
        (root / "mixtures").glob("*/episodes.parquet"))), None)
    if table is None:
        return {}
    eps = pl.read_parquet(table).filter((pl.col("source") == source)
                                        & pl.col("fg_instruction").is_not_null())
    out: dict[tuple[str, str], list[str]] = {}
    for env_id in tasks:
        task = get_task(env_id)
        rows = eps.filter(pl.col("task") == task.raw_instruction)
        for v in task.variants:
            texts = (rows.filter(pl.col("variant") == v.name).group_by("fg_instruction")
                     .len().sort(["len", "fg_instruction"], descending=[True, False]))
            if texts.height:
                out[(task.env_id, v.name)] = texts["fg_instruction"].to_list()
    return out


def _metadata(s: dict, out, seconds: float) -> dict:
    md = {"path": dg.MetadataValue.path(str(out / "trials.parquet")),
          "summary": dg.MetadataValue.path(str(out / "summary.json")),
          "trials": s["trials"], "errors": s["errors"], "seconds": seconds,
          "env_steps": s["env_steps"]}
    for g in s["groups"]:
        tag = f"{g['mode']}_g{g['guidance']:g}"
        md[f"{tag}_success"] = float(g["id"]["success"]["rate"])
        md[f"{tag}_follow_mean"] = float(g["follow_factor_mean"])
        md[f"{tag}_S_mean"] = float(g["S_mean"])
        md[f"{tag}_score_id"] = float(g["score_id"])
    return md


ASSETS = [policy_evaluations]
CHECKS: list = []
SENSORS: list = []
