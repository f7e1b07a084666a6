"""Drafts for one source, from the data root: what the asset and the CLI both call.

Inputs: ``reps/<source>.parquet`` (representatives), ``canonical/<source>/frames.parquet``,
the raw LeRobot dataset (videos, only in a VLM mode) and, where the source is the sim
suite, ``ground_truth.parquet`` beside the dataset for privileged object names (read by
:func:`finevla_policy.sim.recording.load_ground_truth`, the one reader).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import polars as pl

from finevla_pipeline.annotate.drafts import DraftContext, draft_all, jobs_from_tables, summarize
from finevla_pipeline.annotate.frames import EpisodeVideos, load_frames
from finevla_pipeline.annotate.vlm import OpenAIChatClient, ResponseCache
from finevla_pipeline.config import Config, SourceConfig
from finevla_pipeline.storage import DataRoot, episode_id
from finevla_policy.sim.recording import EpisodeTruth, ground_truth_path, load_ground_truth


def _truths(dataset_dir: Path) -> dict[int, EpisodeTruth]:
    """The sim side table through its one typed reader; {} for a source without one."""
    if not ground_truth_path(dataset_dir).is_file():
        return {}
    return load_ground_truth(dataset_dir)


def privileged_objects(dataset_dir: Path, source: str) -> dict[str, dict[str, str]]:
    """episode_id -> {"target": name} from the sim side table: the object the sim's factor
    detector saw lifted (read from the simulator state, not the variant's label)."""
    return {episode_id(source, idx): {"target": t.lifted_object.replace("_", " ")}
            for idx, t in sorted(_truths(dataset_dir).items()) if t.lifted_object}


def privileged_landmarks(dataset_dir: Path, source: str,
                         objects: dict[str, dict[str, str]] | None = None
                         ) -> dict[str, dict[str, list[float]]]:
    """episode_id -> {object name: start position [x, y, z]} of the scene's objects other
    than the episode's target (the sim's ``scene`` record), so a draft can say on top of
    what the target was set down; empty without a side table or a ``scene`` column."""
    out: dict[str, dict[str, list[float]]] = {}
    for idx, t in sorted(_truths(dataset_dir).items()):
        eid = episode_id(source, idx)
        target = ((objects or {}).get(eid) or {}).get("target")
        marks = {name.replace("_", " "): list(xyz) for name, xyz in t.object_starts.items()}
        marks = {n: xyz for n, xyz in marks.items() if n != target}
        if marks and target:
            out[eid] = marks
    return out


def load_inputs(root: DataRoot, source: str) -> tuple[pl.DataFrame, pl.DataFrame]:
    reps_path, frames_path = root.reps(source), root.canonical_frames(source)
    for p, asset in ((reps_path, "representatives"), (frames_path, "canonical_episodes")):
        if not p.is_file():
            raise FileNotFoundError(f"{p}: not found; materialize {asset} for partition "
                                    f"{source!r} first")
    reps = pl.read_parquet(reps_path)
    missing = {"episode_id", "task"} - set(reps.columns)
    if missing:
        raise ValueError(f"{reps_path}: missing columns {sorted(missing)}")
    if "is_representative" in reps.columns:
        reps = reps.filter(pl.col("is_representative"))
    ids = reps["episode_id"].to_list()
    frames = pl.scan_parquet(frames_path).filter(pl.col("episode_id").is_in(ids)).collect()
    return reps, frames


def make_context(cfg: Config, src: SourceConfig, root: DataRoot, mode: str | None = None
                 ) -> tuple[DraftContext, int]:
    """The drafting context and its episode concurrency; ``mode`` overrides the config."""
    fm = cfg.field_map(src)
    spec = cfg.vlm_for(src)
    if src.video == "none" and mode not in (None, "kinematic"):
        raise ValueError(f"source {src.name!r}: mode {mode!r} needs video frames, but the "
                         "source's config says video: none; use mode 'kinematic'")
    mode = "kinematic" if src.video == "none" else mode or (spec.mode if spec else "kinematic")
    if mode == "kinematic":
        return DraftContext(fm), 1
    if spec is None:
        raise ValueError(f"source {src.name!r}: mode {mode!r} needs a vlm endpoint in the config")
    client = OpenAIChatClient(spec, ResponseCache(root.cache_dir("vlm")))
    videos = EpisodeVideos(root.raw_dataset_dir(src.name))

    def loader(eid: str, idx: int, n: int):
        return load_frames(videos, eid, idx, n, main_camera=src.main_camera)

    return (DraftContext(fm, client, mode, loader, spec.contact_sheets),
            max(1, spec.max_concurrency))


def build_drafts(cfg: Config, src: SourceConfig, mode: str | None = None
                 ) -> tuple[pl.DataFrame, dict[str, Any]]:
    root = DataRoot(cfg.root)
    reps, frames = load_inputs(root, src.name)
    objects = privileged_objects(root.raw_dataset_dir(src.name), src.name)
    marks = privileged_landmarks(root.raw_dataset_dir(src.name), src.name, objects)
    jobs = jobs_from_tables(reps, frames, objects, marks)
    ctx, workers = make_context(cfg, src, root, mode)
    try:
        df = draft_all(jobs, ctx, workers)
    finally:
        if ctx.client is not None and hasattr(ctx.client, "close"):
            ctx.client.close()
    return df, summarize(df)
