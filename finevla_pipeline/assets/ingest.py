"""Ingest and canonical assets (per source partition).

- ``raw_episodes``: the source as a LeRobot v3.0 dataset (v3.0 in place, v2.1 converted
  into ``raw/<source>/dataset``, maniskill generated) + ``raw/<source>/index.parquet``
  (its episodes) + ``raw/<source>/rejected.parquet`` (the input episodes an MCAP/HDF5
  conversion rejected, one row each with its reason; empty for other formats).
- ``canonical_episodes``: ``canonical/<source>/frames.parquet`` + ``episodes.parquet``,
  with four asset checks (unit quaternions, no NaN/inf, every raw episode exactly once,
  frames complete and in order per episode). The checks run before the output is swapped
  in: a failing check, or a partition whose episodes are all rejected, fails the step and
  leaves the previous materialization in place.

Bodies are thin: the work is in ``finevla_pipeline.sources`` and ``finevla_pipeline.canonical``.
The checks are declared as ``check_specs`` on the asset and evaluated in the same step, so
they run for every partition materialized.
"""


import dagster as dg
import polars as pl

from finevla_pipeline.assets.common import (
    FineVLAResource,
    counts_by,
    md_preview,
    source_partitions,
    timed,
)
from finevla_pipeline.canonical import checks
from finevla_pipeline.storage import atomic_dir, write_parquet

CHECK_NAMES = ("unit_quaternions", "all_finite", "episodes_complete", "frames_ordered")
CONVERTED = ("mcap", "hdf5")  # formats converted by finevla_pipeline.sources.writer
REJECTED = "rejected.parquet"  # raw/<source>/: input episodes the converter rejected


def video_gate(setting: str) -> str:
    """The video gate's state for the step metadata (the source's ``video:`` setting)."""
    if setting == "none":
        return ("skipped: the source's config says video: none (no video gate; no frames "
                "for VLM drafts, contact sheets or the review page)")
    return "checked"


@dg.asset(partitions_def=source_partitions, group_name="ingest", kinds={"lerobot", "parquet"},
          description="Source as a LeRobot v3.0 dataset + raw/<source>/index.parquet "
                      "(+ rejected.parquet: input episodes the conversion rejected).")
def raw_episodes(context: dg.AssetExecutionContext, finevla: FineVLAResource
                 ) -> dg.MaterializeResult:
    from finevla_pipeline.sources import prepare_source
    from finevla_pipeline.sources.lerobot import build_index
    from finevla_pipeline.sources.writer import rejected_inputs

    cfg, root = finevla.config_and_root()
    src = cfg.source(context.partition_key)
    with timed() as t:
        dataset_dir = prepare_source(cfg, src, root)
        index = build_index(dataset_dir, src.name, video=src.video)
        # converted sources: the input episodes the converter rejected, with their reasons
        rejected = rejected_inputs(dataset_dir if src.format in CONVERTED else None, src.name)
        path = write_parquet(index, root.raw_index(src.name))
        rejected_path = write_parquet(rejected, root.raw_dir(src.name) / REJECTED)
    context.log.info(f"{src.name}: {index.height} episodes from {dataset_dir}, "
                     f"{rejected.height} input episodes rejected")
    return dg.MaterializeResult(metadata={
        "episodes_in": index.height + rejected.height,
        "episodes": index.height,
        "rejected": rejected.height,
        "rejected_by_reason": counts_by(rejected, "reason_code"),
        "rejected_table": dg.MetadataValue.path(str(rejected_path)),
        "rejected_preview": md_preview(rejected.select("origin", "reason")),
        "frames": int(index["length"].sum()) if index.height else 0,
        "tasks": index["task"].n_unique() if index.height else 0,
        "video_status": counts_by(index, "video_status"),
        "video_gate": video_gate(src.video),
        "dataset_dir": dg.MetadataValue.path(str(dataset_dir)),
        "index": dg.MetadataValue.path(str(path)),
        "seconds": t["seconds"],
        "preview": md_preview(index.drop("dataset_dir")),
    })


def _check_results(index: pl.DataFrame, episodes: pl.DataFrame, frames: pl.DataFrame,
                   field_map) -> list[dg.AssetCheckResult]:
    out = []
    for name, (passed, meta) in (
        ("unit_quaternions", checks.unit_quaternions(frames, field_map)),
        ("all_finite", checks.all_finite(frames)),
        ("episodes_complete", checks.episodes_complete(index, episodes, frames)),
        ("frames_ordered", checks.frames_ordered(episodes, frames)),
    ):
        out.append(dg.AssetCheckResult(check_name=name, passed=bool(passed),
                                       metadata={k: dg.MetadataValue.json(v) if
                                                 isinstance(v, list | dict) else v
                                                 for k, v in meta.items()}))
    return out


def refuse_to_write(source: str, episodes: pl.DataFrame,
                    results: list[dg.AssetCheckResult]) -> None:
    """Raise ``dg.Failure`` (nothing written, the previous materialization kept) when every
    episode was rejected or a check failed."""
    reasons = counts_by(episodes.filter(~pl.col("kept")), "reason_code")
    if episodes.height and not episodes["kept"].any():
        first = episodes["reason"][0]
        raise dg.Failure(
            description=f"{source}: all {episodes.height} episodes rejected ({reasons}); "
                        f"nothing written, the previous output is kept. First: {first}",
            metadata={"rejected_by_reason": dg.MetadataValue.json(reasons),
                      "preview": md_preview(episodes.select("episode_id", "reason"))})
    failed = [r for r in results if not r.passed]
    if failed:
        names = ", ".join(r.check_name for r in failed)
        raise dg.Failure(
            description=f"{source}: asset check(s) {names} failed; nothing written, the "
                        "previous output is kept",
            metadata={r.check_name: dg.MetadataValue.json(
                {k: getattr(v, "value", v) for k, v in r.metadata.items()}) for r in failed})


@dg.asset(partitions_def=source_partitions, group_name="canonical", deps=[raw_episodes],
          kinds={"parquet"},
          check_specs=[dg.AssetCheckSpec(n, asset="canonical_episodes") for n in CHECK_NAMES],
          description="Canonical frames + per-episode quality figures and gate verdicts.")
def canonical_episodes(context: dg.AssetExecutionContext, finevla: FineVLAResource
                       ) -> dg.MaterializeResult:
    from finevla_pipeline.canonical.pipeline import canonicalize_source
    from finevla_pipeline.dedupe.consistency import consistency_gate

    cfg, root = finevla.config_and_root()
    src = cfg.source(context.partition_key)
    index_path = root.raw_index(src.name)
    if not index_path.is_file():
        raise FileNotFoundError(f"{index_path}: not found; materialize raw_episodes "
                                f"for partition {src.name!r} first")
    index = pl.read_parquet(index_path)
    field_map = cfg.field_map(src)
    with timed() as t:
        dataset_dir = index["dataset_dir"][0] if index.height else str(root.raw_dataset_dir(src.name))
        frames, episodes = canonicalize_source(dataset_dir, index, field_map, src.thresholds,
                                               src.name, video=src.video)
        refuse_to_write(src.name, episodes, [])  # all rejected: fail before the DTW gate
        # SPEC §2, second half: action targets vs next states (DTW), then keep kept frames only
        episodes, gate = consistency_gate(frames, episodes, field_map, src.thresholds, cfg.dtw,
                                          threads=cfg.dtw.threads)
        frames = frames.filter(pl.col("episode_id").is_in(
            episodes.filter(pl.col("kept"))["episode_id"].implode()))
        # every check runs before the swap: a failing one leaves the previous output in place
        results = _check_results(index, episodes, frames, field_map)
        refuse_to_write(src.name, episodes, results)
        with atomic_dir(root.canonical_dir(src.name)) as tmp:
            write_parquet(frames, tmp / "frames.parquet")
            write_parquet(episodes, tmp / "episodes.parquet")
    kept = episodes.filter(pl.col("kept"))
    context.log.info(f"{src.name}: kept {kept.height}/{episodes.height} episodes")
    return dg.MaterializeResult(
        metadata={
            "episodes": episodes.height, "kept": kept.height,
            "rejected": episodes.height - kept.height,
            "frames": frames.height,
            "rejected_by_reason": counts_by(episodes.filter(~pl.col("kept")), "reason_code"),
            "video_status": counts_by(episodes, "video_status"),
            "video_gate": video_gate(src.video),
            "consistency_threshold": gate.get("threshold"),
            "consistency_threshold_source": str(gate.get("threshold_source")),
            "consistency_rejected": int(gate.get("rejected") or 0),
            "consistency_judged": int(gate.get("judged") or 0),
            "consistency_skipped": str(gate.get("skipped") or "no"),
            "consistency_skipped_slices": dg.MetadataValue.json(gate.get("skipped_slices") or {}),
            "mean_sq_jerk_median": float(kept["mean_sq_jerk"].median() or 0.0)
            if kept.height else 0.0,
            "frames_path": dg.MetadataValue.path(str(root.canonical_frames(src.name))),
            "episodes_path": dg.MetadataValue.path(str(root.canonical_episodes(src.name))),
            "seconds": t["seconds"],
            "preview": md_preview(episodes.drop("task")),
        },
        check_results=results,
    )


ASSETS = [raw_episodes, canonical_episodes]
CHECKS: list = []  # the canonical checks are check_specs of canonical_episodes (above)
SENSORS: list = []
