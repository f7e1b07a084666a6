"""The report asset: ``pipeline_report`` (group "report", no partitions), a fan-in over
whatever is materialized under the data root; writes ``report/index.html`` (self-contained)
and ``report/report.json``. The collection and rendering live in ``finevla_pipeline.report``.
"""

import dagster as dg

from finevla_pipeline.assets.common import FineVLAResource, timed

_ALL = dg.AllPartitionMapping()
UPSTREAM = [dg.AssetDep(name, partition_mapping=_ALL)
            for name in ("canonical_episodes", "trajectory_clusters", "verified_annotations",
                         "training_mixtures", "policy_evaluations")] + [dg.AssetDep("bench_scores")]
TIMED_ASSETS = ("raw_episodes", "canonical_episodes", "dtw_distances", "trajectory_clusters",
                "representatives", "annotation_drafts", "verified_annotations",
                "training_mixtures", "policy_checkpoints", "policy_evaluations", "bench_scores")


def stage_timings(instance: dg.DagsterInstance) -> dict[str, dict[str, float]]:
    """Asset -> partition -> the ``seconds`` metadata of its latest materialization."""
    out: dict[str, dict[str, float]] = {}
    for name in TIMED_ASSETS:
        recs = instance.fetch_materializations(
            dg.AssetRecordsFilter(asset_key=dg.AssetKey(name)), limit=200).records
        for rec in reversed(recs):  # newest first in the result: oldest first here
            mat = rec.asset_materialization
            sec = mat.metadata.get("seconds") if mat else None
            if sec is not None and hasattr(sec, "value"):
                out.setdefault(name, {})[str(mat.partition or "-")] = float(sec.value)
    return out


@dg.asset(group_name="report", deps=UPSTREAM, kinds={"html"},
          description="The pipeline report: data, dedupe, the FG:Raw curve, the steerability "
                      "table with rollout thumbnails, benchmark scores; report/index.html "
                      "(self-contained) + report/report.json.")
def pipeline_report(context: dg.AssetExecutionContext, finevla: FineVLAResource
                    ) -> dg.MaterializeResult:
    from finevla_pipeline.report.collect import collect
    from finevla_pipeline.report.render import write_report

    cfg, root = finevla.config_and_root()
    with timed() as t:
        data = collect(root.root, [s.name for s in cfg.sources], stage_timings(context.instance))
        paths = write_report(data, root.root / "report")
    n_eval = len(data["evaluations"])
    context.log.info(f"report: {len(data['data'])} sources, {n_eval} evaluations -> "
                     f"{paths['html']}")
    return dg.MaterializeResult(metadata={
        "path": dg.MetadataValue.path(str(paths["html"])),
        "url": dg.MetadataValue.url(paths["html"].resolve().as_uri()),
        "json": dg.MetadataValue.path(str(paths["json"])),
        "evaluations": n_eval, "mixtures": len(data["mixtures"]),
        "bench": data["bench"] is not None, "seconds": t["seconds"],
        "open": dg.MetadataValue.md("`finevla report open` serves it on 127.0.0.1")})


ASSETS = [pipeline_report]
CHECKS: list = []
SENSORS: list = []
