"""RoboFine-Bench assets (group ``bench``): items, predictions per model, scores.

``bench_predictions`` has one static partition per model of the config's ``bench.models``
(baselines ``signal``, ``facts``, ``chance`` by default; add ``kind: vlm`` models with an
OpenAI-compatible endpoint). The library code is in ``finevla_pipeline.bench``.
"""

import dagster as dg

from finevla_pipeline.assets.common import FineVLAResource, code_location_config, timed


def _model_names() -> list[str]:
    try:
        return [m.name for m in code_location_config().bench.models]
    except Exception as err:  # surfaced when the code location loads
        raise RuntimeError(f"cannot build bench model partitions: {err}") from err


bench_model_partitions = dg.StaticPartitionsDefinition(_model_names())


@dg.asset(group_name="bench",
          deps=[dg.AssetKey("verified_annotations"), dg.AssetKey("canonical_episodes")],
          description="RoboFine-Bench items from verified annotations of the bench split and "
                      "their facts: bench/items/vqa.jsonl, captions.jsonl, episodes.parquet.")
def bench_items(context: dg.AssetExecutionContext, finevla: FineVLAResource
                ) -> dg.MaterializeResult:
    from finevla_pipeline.bench.pipeline import build_items

    cfg = finevla.config()
    with timed() as t:
        meta = build_items(cfg)
    context.log.info("bench: %d episodes, %d questions", meta["episodes"], meta["questions"])
    return dg.MaterializeResult(metadata={
        "episodes": meta["episodes"], "candidates": meta["candidates"],
        "questions": meta["questions"], "caption_items": meta["caption_items"],
        "facts": meta["facts"], "by_dimension": dg.MetadataValue.json(meta["by_dimension"]),
        "by_answer_type": dg.MetadataValue.json(meta["by_answer_type"]),
        "skipped": dg.MetadataValue.json(meta["skipped"]), "seconds": t["seconds"]})


@dg.asset(group_name="bench", partitions_def=bench_model_partitions, deps=[bench_items],
          description="One model's answers (VQA, easy/hard captions) to the bench: "
                      "bench/predictions/<model>/*.parquet; failed requests keep their rows.")
def bench_predictions(context: dg.AssetExecutionContext, finevla: FineVLAResource
                      ) -> dg.MaterializeResult:
    from finevla_pipeline.bench.pipeline import run_predictions

    cfg = finevla.config()
    with timed() as t:
        meta = run_predictions(cfg, context.partition_key, progress=True)
    return dg.MaterializeResult(metadata={
        **{k: v for k, v in meta.items() if k != "failure_reasons"},
        "failure_reasons": dg.MetadataValue.json(meta["failure_reasons"]),
        "seconds": t["seconds"]})


@dg.asset(group_name="bench", deps=[bench_predictions],
          description="SPEC §8 scores of every model with predictions: bench/scores.parquet "
                      "(long table), judgements.parquet, scores.md.")
def bench_scores(context: dg.AssetExecutionContext, finevla: FineVLAResource
                 ) -> dg.MaterializeResult:
    from finevla_pipeline.bench.pipeline import run_scores

    cfg = finevla.config()
    with timed() as t:
        meta = run_scores(cfg)
    return dg.MaterializeResult(metadata={
        "path": dg.MetadataValue.path(meta["path"]), "models": meta["models"],
        "missing_predictions": meta["missing_predictions"], "rows": meta["rows"],
        "table": dg.MetadataValue.md(meta["table"]), "seconds": t["seconds"]})


@dg.asset_check(asset=bench_items, description="Every question well formed: 4-8 unique "
                 "options with the answer exactly once, yes/no and number answers valid, no "
                 "answer written into its question, unique ids.")
def bench_items_valid(finevla: FineVLAResource) -> dg.AssetCheckResult:
    from finevla_pipeline.bench.build import items_dir
    from finevla_pipeline.bench.items import item_problems, read_vqa
    from finevla_pipeline.storage import DataRoot

    problems = item_problems(read_vqa(items_dir(DataRoot(finevla.config().root)) / "vqa.jsonl"))
    return dg.AssetCheckResult(passed=not problems, metadata={
        "problems": len(problems), "first": dg.MetadataValue.json(problems[:10])})


ASSETS = [bench_items, bench_predictions, bench_scores]
CHECKS: list = [bench_items_valid]
SENSORS: list = []
