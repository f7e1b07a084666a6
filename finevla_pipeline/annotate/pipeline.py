"""Drafts for one source, from the data root: what the asset and the CLI both call.

Inputs: ``reps/<source>.parquet`` (representatives), ``canonical/<source>/frames.parquet``,
the raw LeRobot dataset (videos, only in a VLM mode) and, where the source is the sim
suite, ``ground_truth.parquet`` beside the dataset for privileged object names.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import polars as pl

from finevla_pipeline.annotate.drafts import DraftContext, draft_all, jobs_from_tables, summarize
from finevla_pipeline.annotate.frames import EpisodeVideos, load_frames
from finevla_pipeline.annotate.vlm import OpenAIChatClient, ResponseCache
from finevla_pipeline.config import Config, SourceConfig
from finevla_pipeline.storage import DataRoot, episode_id

GROUND_TRUTH = "ground_truth.parquet"
_TARGET_COLS = ("target_name", "target_object", "target")


def _detected_target(detected: object) -> str | None:
    """The object the sim's detector saw lifted (sim state, not the variant's label)."""
    if not isinstance(detected, str) or not detected:
        return None
    try:
        name = json.loads(detected).get("lifted_object")
    except (json.JSONDecodeError, AttributeError) as err:
        raise ValueError(f"ground truth 'detected' is not a JSON object: {detected[:80]!r}"
                         ) from err
    return name if isinstance(name, str) and name else None


def privileged_objects(dataset_dir: Path, source: str) -> dict[str, dict[str, str]]:
    """episode_id -> {"target": name} from the sim side table, where it names targets.

    A column of ``_TARGET_COLS`` wins; else the sim's ``detected`` record (what its factor
    detector read from the simulator state: the object that was actually lifted)."""
    path = dataset_dir / GROUND_TRUTH
    if not path.is_file():
        return {}
    df = pl.read_parquet(path)
    if "episode_index" not in df.columns:
        return {}
    col = next((c for c in _TARGET_COLS if c in df.columns), None)
    out: dict[str, dict[str, str]] = {}
    if col is not None:
        pairs = df.select("episode_index", col).unique("episode_index").iter_rows()
    elif "detected" in df.columns:
        pairs = ((i, _detected_target(d)) for i, d in
                 df.select("episode_index", "detected").unique("episode_index").iter_rows())
    else:
        return {}
    for idx, name in pairs:
        if isinstance(name, str) and name:
            out[episode_id(source, idx)] = {"target": name.replace("_", " ")}
    return out


def privileged_landmarks(dataset_dir: Path, source: str,
                         objects: dict[str, dict[str, str]] | None = None
                         ) -> dict[str, dict[str, list[float]]]:
    """episode_id -> {object name: start position [x, y, z]} of the scene's objects other
    than the episode's target (the sim's ``scene`` record), so a draft can say on top of
    what the target was set down; empty without a side table or a ``scene`` column."""
    path = dataset_dir / GROUND_TRUTH
    if not path.is_file():
        return {}
    df = pl.read_parquet(path)
    if "scene" not in df.columns or "episode_index" not in df.columns:
        return {}
    out: dict[str, dict[str, list[float]]] = {}
    for idx, raw in df.select("episode_index", "scene").unique("episode_index").iter_rows():
        eid = episode_id(source, idx)
        try:
            scene = json.loads(raw) if isinstance(raw, str) and raw else {}
        except json.JSONDecodeError as err:
            raise ValueError(f"{path}: episode {idx}: ground truth 'scene' is not JSON: "
                             f"{raw[:80]!r}") from err
        target = ((objects or {}).get(eid) or {}).get("target")
        marks = {str(name).replace("_", " "): [float(v) for v in pose[:3]]
                 for name, pose in (scene.get("objects") or {}).items()}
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
