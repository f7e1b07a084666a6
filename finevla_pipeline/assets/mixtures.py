"""Training-mixture assets (SPEC §9): ``training_mixtures``, one static partition per FG:Raw
ratio key, writing ``mixtures/<ratio>/`` (manifest.parquet, episodes.parquet, stats.json),
and the ``fg_fraction_matches`` check, which draws one simulated epoch from the written
manifest with the run's seed (``train.seed``).

The asset reads every training source's partition of the per-source assets: they are
declared as deps with an ``AllPartitionMapping`` (lineage in the UI), and a missing table
fails with the source and the asset to materialize.
"""


import dagster as dg

from finevla_pipeline.assets.common import FineVLAResource, md_preview, timed
from finevla_pipeline.mixtures.ratios import RATIO_KEYS

ratio_partitions = dg.StaticPartitionsDefinition(list(RATIO_KEYS))

UPSTREAM = [dg.AssetDep(name, partition_mapping=dg.AllPartitionMapping())
            for name in ("raw_episodes", "canonical_episodes", "verified_annotations")]


@dg.asset(partitions_def=ratio_partitions, group_name="train", deps=UPSTREAM,
          kinds={"parquet"},
          description="FG:Raw training mixture of one ratio: manifest (episode, source, "
                      "instruction kind, instruction, draw weight), excluded episodes with "
                      "their reason, stats incl. instruction lengths in words and tokens.")
def training_mixtures(context: dg.AssetExecutionContext, finevla: FineVLAResource
                      ) -> dg.MaterializeResult:
    from finevla_pipeline.mixtures.build import write_mixture
    from finevla_pipeline.mixtures.stats import length_markdown

    cfg = finevla.config()
    with timed() as t:
        mix, out = write_mixture(cfg, context.partition_key)
    s = mix.stats
    context.log.info(f"mixture {mix.ratio}: {s['rows']} rows over {s['episodes']} episodes, "
                     f"excluded {s['excluded']}")
    return dg.MaterializeResult(metadata={
        "path": dg.MetadataValue.path(str(out / "manifest.parquet")),
        "rows": s["rows"], "episodes": s["episodes"], "frames": s["frames"],
        "episodes_with_fg": s["episodes_with_fg"], "mode": s["mode"], "fg_set": s["fg_set"],
        "fg_fraction": s["fg_fraction"],
        "by_kind": dg.MetadataValue.json(s["by_kind"]),
        "excluded": dg.MetadataValue.json(s["excluded"]),
        "instruction_lengths": dg.MetadataValue.md(length_markdown(s["lengths"])),
        "seconds": t["seconds"],
        "preview": md_preview(mix.manifest.select("episode_id", "instruction_kind", "weight",
                                                  "instruction"))})


@dg.asset_check(asset=training_mixtures, partitions_def=ratio_partitions, blocking=True,
                description="One simulated epoch drawn with train.seed: the observed FG "
                            "fraction (pairing: per trajectory) is within 2 points of "
                            "a/(a+b).")
def fg_fraction_matches(context: dg.AssetCheckExecutionContext, finevla: FineVLAResource
                        ) -> dg.AssetCheckResult:
    from finevla_pipeline.mixtures.build import load_manifest
    from finevla_pipeline.mixtures.ratios import parse_ratio
    from finevla_pipeline.mixtures.sampling import check_fraction

    cfg = finevla.config()
    key = context.partition_key
    res = check_fraction(load_manifest(cfg.root, key), parse_ratio(key), cfg.train.mode,
                         cfg.train.seed, cfg.train.epoch_draws)
    return dg.AssetCheckResult(passed=res.passed, metadata={"ratio": key,
                                                            **res.as_metadata()})


ASSETS = [training_mixtures]
CHECKS = [fg_fraction_matches]
SENSORS: list = []
