"""Policy training asset: ``policy_checkpoints``, multi-partitioned ratio x head (7 x 2),
downstream of ``training_mixtures``, writing ``policies/<ratio>/<head>/`` (model.safetensors,
config.json, normalization.json, loss.csv, loss.png, train_state.pt) for the first of
``train.seeds`` and ``policies/<ratio>/seeds/<k>/<head>/`` for each further trainer seed.
The model and trainer are ``finevla_policy``; the TrainingSet comes from
``finevla_pipeline.train_data``.
"""

# no "from __future__ import annotations": Dagster reads the run-config annotation
import dagster as dg
from pydantic import Field

from finevla_pipeline.assets.common import FineVLAResource, timed
from finevla_pipeline.mixtures.ratios import RATIO_KEYS

HEADS = ("oft", "flow")
ratio_head_partitions = dg.MultiPartitionsDefinition(
    {"ratio": dg.StaticPartitionsDefinition(list(RATIO_KEYS)),
     "head": dg.StaticPartitionsDefinition(list(HEADS))})


class TrainRunConfig(dg.Config):
    """Run config of ``policy_checkpoints``: the preset (smoke | cpu | paper) and overrides
    (0 / "" = the preset's value)."""

    preset: str = "cpu"
    steps: int = 0
    batch_size: int = 0
    device: str = ""
    threads: int = 0
    resume: bool = False
    # the camera path (empty / "" / 0 = the preset's: state only)
    cameras: list[str] = Field(default_factory=list)
    image_encoder: str = ""
    image_size: int = 0


def _overrides(rc: TrainRunConfig) -> dict:
    out = {"steps": rc.steps, "batch_size": rc.batch_size, "device": rc.device,
           "threads": rc.threads}
    return {k: v for k, v in out.items() if v}


@dg.asset(partitions_def=ratio_head_partitions, group_name="train",
          deps=[dg.AssetDep("training_mixtures",
                            partition_mapping=dg.MultiToSingleDimensionPartitionMapping(
                                partition_dimension_name="ratio"))],
          kinds={"pytorch", "safetensors"},
          description="Steerable policy trained on one FG:Raw mixture with one action head "
                      "(OFT or flow matching), one per trainer seed of train.seeds: weights, "
                      "config, normalisation, loss curve.")
def policy_checkpoints(context: dg.AssetExecutionContext, config: TrainRunConfig,
                       finevla: FineVLAResource) -> dg.MaterializeResult:
    from finevla_pipeline.train_data import policy_overrides, train_mixture_policy

    keys = context.partition_key.keys_by_dimension
    ratio, head = keys["ratio"], keys["head"]
    cfg = finevla.config()
    seeds = cfg.train.trainer_seeds
    runs, ts = [], None
    with timed() as t:
        for seed in seeds:  # the primary first: an interrupted run has it
            res, ts = train_mixture_policy(cfg, ratio, head, config.preset, seed=seed,
                                           policy=policy_overrides(config.cameras,
                                                                   config.image_encoder,
                                                                   config.image_size),
                                           train=_overrides(config), resume=config.resume,
                                           progress=False, training_set=ts)
            context.log.info(f"policy {ratio}/{head} seed {seed}: {res.steps} steps, train "
                             f"loss {res.train_loss:.4f}, val {res.val_loss}, "
                             f"{res.steps_per_s:.1f} steps/s -> {res.out_dir}")
            runs.append((seed, res))
    res = runs[0][1]
    md = {"path": dg.MetadataValue.path(str(res.out_dir)),
          "preset": config.preset, "params": res.params, "steps": res.steps,
          "train_loss": res.train_loss, "val_loss": _nan(res.val_loss),
          "steps_per_s": round(res.steps_per_s, 2),
          "samples_per_s": round(res.samples_per_s, 1), "seconds": round(t["seconds"], 1),
          "episodes": len(ts.episodes), "rows": len(ts.rows),
          "train_episodes": res.train_episodes, "val_episodes": res.val_episodes,
          "state_dim": ts.state_dim, "action_dim": ts.action_dim,
          "cameras": ", ".join(ts.cameras) or "none",
          "loss_plot": dg.MetadataValue.md(_img(res.out_dir / "loss.png"))}
    if len(runs) > 1:
        md |= {"seeds": ", ".join(str(k) for k, _ in runs),
               "val_loss_by_seed": dg.MetadataValue.json(
                   {str(k): r.val_loss for k, r in runs}),
               "train_loss_by_seed": dg.MetadataValue.json(
                   {str(k): r.train_loss for k, r in runs})}
    return dg.MaterializeResult(metadata=md)


def _nan(x: float | None) -> float:
    return float("nan") if x is None else x


def _img(path) -> str:
    import base64

    data = base64.b64encode(path.read_bytes()).decode()
    return f"![loss curve](data:image/png;base64,{data})"


ASSETS = [policy_checkpoints]
