"""The ``annotation_drafts`` asset (per source): drafts for the representatives.

Writes ``drafts/<source>.parquet`` (see ``finevla_pipeline.annotate.drafts``). Without a VLM
endpoint in the config the signal-grounded kinematic annotator drafts every episode; with
one, ``vlm.mode`` picks ``vlm`` (the model decides the steps) or ``hybrid`` (the signal
skeleton fixes them). The body is thin: the work is in ``finevla_pipeline.annotate``.
"""


import dagster as dg

from finevla_pipeline.assets.common import FineVLAResource, md_preview, source_partitions, timed
from finevla_pipeline.storage import write_parquet

TIMING_COLUMNS = ("seconds", "vlm_seconds")

UPSTREAM = [dg.AssetKey("representatives")]


@dg.asset(partitions_def=source_partitions, group_name="annotate", deps=UPSTREAM,
          kinds={"parquet"},
          description="Fine-grained step drafts for the representatives: drafts/<source>.parquet.")
def annotation_drafts(context: dg.AssetExecutionContext, finevla: FineVLAResource
                      ) -> dg.MaterializeResult:
    from finevla_pipeline.annotate.pipeline import build_drafts

    cfg, root = finevla.config_and_root()
    src = cfg.source(context.partition_key)
    with timed() as t:
        df, summary = build_drafts(cfg, src)
        # wall-clock timings go to the metadata only: the table stays byte-identical on re-runs
        path = write_parquet(df.drop([c for c in TIMING_COLUMNS if c in df.columns]),
                             root.drafts(src.name))
    context.log.info(f"{src.name}: {summary['ok']}/{summary['episodes']} drafts ok "
                     f"({', '.join(summary['annotators'])})")
    if summary["failed"]:
        context.log.warning(f"{src.name}: {summary['failed']} drafts failed: "
                            f"{summary['failure_reasons']}")
    meta = {k: (dg.MetadataValue.json(v) if isinstance(v, list | dict) else v)
            for k, v in summary.items() if v is not None}
    meta.update(path=dg.MetadataValue.path(str(path)), seconds=t["seconds"],
                preview=md_preview(df.select("episode_id", "annotator", "status", "n_steps",
                                             "words", "steps_json")))
    return dg.MaterializeResult(metadata=meta)


ASSETS = [annotation_drafts]
CHECKS: list = []
SENSORS: list = []
