"""Human verification assets (SPEC §7): the review queue, the verified table, the FG export
and a sensor that re-materializes ``verified_annotations`` for sources with new verdicts."""


import json

import dagster as dg
from pydantic import Field

from finevla_pipeline.assets.common import (
    FineVLAResource,
    counts_by,
    md_preview,
    source_partitions,
    timed,
)
from finevla_pipeline.review import pipeline as review_pipeline
from finevla_pipeline.storage import DataRoot, atomic_dir, write_parquet

# upstream assets of the annotation and dedupe stages (drafts/<s>.parquet, clusters/<s>.parquet)
UPSTREAM = [dg.AssetKey("annotation_drafts"), dg.AssetKey("trajectory_clusters")]


@dg.asset(partitions_def=source_partitions, group_name="review", deps=UPSTREAM,
          description="Drafts imported into the review store (idempotent); the sim source is "
                      "reviewed by the sim oracle.")
def review_queue(context: dg.AssetExecutionContext, finevla: FineVLAResource
                 ) -> dg.MaterializeResult:
    cfg = finevla.config()
    src = cfg.source(context.partition_key)
    with review_pipeline.store_session(cfg) as store, timed() as t:
        report = review_pipeline.import_source(store, cfg, src)
        progress = store.progress(src.name)
    return dg.MaterializeResult(metadata={
        "import": dg.MetadataValue.json(report), **{k: int(v) for k, v in progress.items()},
        "seconds": t["seconds"]})


LABEL_CHECK = "propagated_labels_match_ground_truth"


@dg.asset(partitions_def=source_partitions, group_name="review", deps=[review_queue],
          check_specs=[dg.AssetCheckSpec(LABEL_CHECK, asset="verified_annotations",
                                         description="No propagated label names a factor "
                                         "the sim ground truth contradicts (sources with "
                                         "ground truth; others pass with a note).")],
          description="Approved records only (final steps, per-dimension verdicts, reviewer, "
                      "time, edit distance) plus propagation to cluster members through the "
                      "facts gate; label accuracy against the sim ground truth.")
def verified_annotations(context: dg.AssetExecutionContext, finevla: FineVLAResource
                         ) -> dg.MaterializeResult:
    cfg = finevla.config()
    src = cfg.source(context.partition_key)
    with review_pipeline.store_session(cfg) as store, timed() as t:
        df, gate_info = review_pipeline.build_verified_report(store, cfg, src)
        path = write_parquet(df, DataRoot(cfg.root).verified(src.name))
    accuracy, check = label_accuracy_and_check(cfg, src, df)
    return dg.MaterializeResult(metadata={
        "path": dg.MetadataValue.path(str(path)), "rows": df.height, "seconds": t["seconds"],
        "by_provenance": dg.MetadataValue.json(counts_by(df, "provenance")),
        "by_decision": dg.MetadataValue.json(counts_by(df, "decision")),
        "by_reviewer": dg.MetadataValue.json(counts_by(df, "reviewer")),
        "propagation_gate": dg.MetadataValue.json(gate_info),
        "label_accuracy": dg.MetadataValue.json(accuracy),
        "mean_edit_distance": float(df["edit_distance"].mean() or 0.0) if df.height else 0.0,
        "preview": md_preview(df.select("episode_id", "provenance", "reviewer", "decision",
                                        "edit_distance", "dtw_distance", "propagation_reason",
                                        "steps_json"))},
        check_results=[check])


def label_accuracy_and_check(cfg, src, df) -> tuple[dict, dg.AssetCheckResult]:
    """Per provenance, the share of labels whose named factors match the sim ground truth;
    the check fails when a propagated label contradicts it."""
    from finevla_pipeline.review.label_facts import label_accuracy
    from finevla_policy.sim.recording import ground_truth_path, load_ground_truth

    ddir = review_pipeline.dataset_dir(cfg, src)
    if src.format != "maniskill" or not ground_truth_path(ddir).is_file():
        return {"note": "no ground truth for this source"}, dg.AssetCheckResult(
            check_name=LABEL_CHECK, passed=True, metadata={"note": "no ground truth"})
    accuracy, bad = label_accuracy(df.to_dicts(), load_ground_truth(ddir))
    return accuracy, dg.AssetCheckResult(
        check_name=LABEL_CHECK, passed=not bad, severity=dg.AssetCheckSeverity.ERROR,
        metadata={"contradicting_propagated": len(bad),
                  "examples": dg.MetadataValue.json(bad[:20]),
                  "label_accuracy": dg.MetadataValue.json(accuracy)})


class FGExportConfig(dg.Config):
    """Run config of ``fg_lerobot_dataset``."""

    instruction: str = Field(default="raw", description=(
        "what `task` holds for labelled episodes: raw (the original task), fg (the FG "
        "instruction) or both ('<task>: <FG>'); the fg_* features are written in every mode"))


@dg.asset(partitions_def=source_partitions, group_name="review", deps=[verified_annotations],
          description="LeRobot v3.0 copy of the source dataset with the FG instruction per "
                      "frame next to the original task (config `instruction`: raw | fg | both "
                      "sets what `task` holds).")
def fg_lerobot_dataset(context: dg.AssetExecutionContext, finevla: FineVLAResource,
                       config: FGExportConfig) -> dg.MaterializeResult:
    import polars as pl

    from finevla_pipeline.review.export import export_fg

    cfg = finevla.config()
    src = cfg.source(context.partition_key)
    vpath = DataRoot(cfg.root).verified(src.name)
    if not vpath.is_file():
        raise FileNotFoundError(f"{vpath}: not found; materialize verified_annotations for "
                                f"partition {src.name!r} first")
    verified = pl.read_parquet(vpath)
    out = review_pipeline.export_dir(cfg, src.name)
    with timed() as t, atomic_dir(out) as tmp:
        counts = export_fg(review_pipeline.dataset_dir(cfg, src), verified, tmp / "lerobot",
                           repo_id=f"finevla/{src.name}_fg", instruction=config.instruction)
    return dg.MaterializeResult(metadata={"path": dg.MetadataValue.path(str(out / "lerobot")),
                                          "seconds": t["seconds"],
                                          "instruction": config.instruction, **counts})


@dg.sensor(asset_selection=[verified_annotations, fg_lerobot_dataset],
           minimum_interval_seconds=30,
           default_status=dg.DefaultSensorStatus.RUNNING,
           description="Polls the review store; requests verified_annotations and the FG "
                       "export for every source with verdicts newer than the cursor.")
def review_verdicts_sensor(context: dg.SensorEvaluationContext, finevla: FineVLAResource
                           ) -> dg.SensorResult:
    cfg = finevla.config()
    with review_pipeline.store_session(cfg) as store:
        marks = store.verdict_marks()
    return sensor_result(marks, context.cursor, source_partitions.get_partition_keys())


def sensor_result(marks: dict[str, int], cursor: str | None,
                  known: list[str]) -> dg.SensorResult:
    """Run requests for sources whose newest verdict id moved past the cursor (pure function).

    The cursor advances only for the sources it requests runs for: a source that is not a
    partition yet keeps its verdicts pending until it becomes one. A newest id *below* the
    cursor means the review store was replaced (ids restart), so it counts as new too.
    """
    try:
        seen: dict[str, int] = json.loads(cursor) if cursor else {}
    except ValueError as err:
        seen, why = {}, str(err)
    else:
        why = "" if isinstance(seen, dict) else f"expected a JSON object, got {seen!r}"
    if why:
        raise ValueError(f"review_verdicts_sensor: unreadable cursor {cursor!r}: {why}; "
                         "reset the sensor's cursor in the UI")
    new = {s: m for s, m in sorted(marks.items()) if s in known and m != seen.get(s)}
    if not new:
        return dg.SensorResult(run_requests=[], skip_reason="no new verdicts")
    requests = [dg.RunRequest(partition_key=s, run_key=f"verified:{s}:{m}")
                for s, m in new.items()]
    return dg.SensorResult(run_requests=requests,
                           cursor=json.dumps({**seen, **new}, sort_keys=True))


ASSETS = [review_queue, verified_annotations, fg_lerobot_dataset]
CHECKS: list = []
SENSORS = [review_verdicts_sensor]
