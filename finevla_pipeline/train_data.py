"""Build the policy's :class:`~finevla_policy.data.TrainingSet` from a mixture.

Inputs: ``mixtures/<ratio>/manifest.parquet`` (the draws), ``canonical/<source>/frames.parquet``
(canonical state and absolute action targets) and, where the source has it, the raw LeRobot
dataset's ``observation.environment_state`` (object state). State vector = the canonical
state slices in field-map order, then the object state (the evaluation builds the same
vector from the env); action vector = the canonical action slices in field-map order.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import polars as pl

from finevla_pipeline.config import Config
from finevla_pipeline.storage import DataRoot
from finevla_policy.data import EpisodeArrays, ManifestRow, TrainingSet

ENV_STATE = "observation.environment_state"


class TrainingDataError(ValueError):
    """Bad or missing training input (names the file, episode and field)."""


def _columns(cfg: Config, source: str, frames_cols: list[str]) -> tuple[list[str], list[str]]:
    src = next((s for s in cfg.sources if s.name == source), None)
    if src is None:
        raise TrainingDataError(f"mixture source {source!r} is not configured in "
                                f"{cfg.config_path}")
    names = [sl.name for sl in cfg.field_map(src).slices]
    state = [f"state.{n}" for n in names if f"state.{n}" in frames_cols]
    action = [f"action.{n}" for n in names if f"action.{n}" in frames_cols]
    if not state or not action:
        raise TrainingDataError(f"source {source!r}: canonical frames have no state.* or "
                                f"action.* columns of the field map {names}")
    return state, action


def _stack(df: pl.DataFrame, cols: list[str]) -> np.ndarray:
    parts = [df[c].to_numpy().reshape(df.height, -1) for c in cols]
    return np.concatenate(parts, axis=1).astype(np.float32)


def _layout(df: pl.DataFrame, state_cols: list[str], env_width: int) -> dict[str, list[int]]:
    """One observation group per arm-ish prefix would be finer; we keep two groups:
    proprio (every canonical state slice) and object (the environment state)."""
    width = sum(int(np.prod(df[c].dtype.shape)) for c in state_cols)
    layout = {"proprio": [0, width]}
    if env_width:
        layout["object"] = [width, width + env_width]
    return layout


def _dataset_dir(root: DataRoot, source: str) -> Path:
    idx = root.raw_index(source)
    if not idx.is_file():
        raise TrainingDataError(f"{idx}: not found; materialize raw_episodes for {source!r}")
    dirs = pl.read_parquet(idx, columns=["dataset_dir"])["dataset_dir"].drop_nulls().unique()
    return Path(dirs[0]) if len(dirs) else root.raw_dataset_dir(source)


def environment_state(dataset_dir: Path) -> pl.DataFrame | None:
    """(episode_index, frame_index, env) of the raw LeRobot dataset, or None when its
    info.json declares no observation.environment_state."""
    info = dataset_dir / "meta" / "info.json"
    if not info.is_file():
        raise TrainingDataError(f"{info}: not found (raw LeRobot dataset of the source)")
    if ENV_STATE not in json.loads(info.read_text()).get("features", {}):
        return None
    files = sorted((dataset_dir / "data").rglob("*.parquet"))
    if not files:
        raise TrainingDataError(f"{dataset_dir / 'data'}: no parquet files")
    df = pl.concat([pl.read_parquet(f, columns=["episode_index", "frame_index", ENV_STATE])
                    for f in files])
    return df.rename({ENV_STATE: "env"})


def _camera_frames(root: DataRoot, dataset_dir: Path, cameras: list[str], size: int
                   ) -> dict[str, tuple[np.ndarray, dict[int, tuple[int, int]]]]:
    """camera -> (the memory-mapped uint8 frame cache, episode rows): decoded once per
    dataset, camera and size into ``<data_root>/cache/frames/``."""
    from finevla_policy.frames import (
        build_frame_cache,
        camera_key,
        episode_frame_rows,
        open_frame_cache,
    )

    out = {}
    for cam in cameras:
        try:
            key = camera_key(dataset_dir, cam)
        except KeyError as exc:
            raise TrainingDataError(str(exc.args[0])) from exc
        cache = build_frame_cache(dataset_dir, key, size, root.cache_dir("frames"))
        out[cam] = (open_frame_cache(cache), episode_frame_rows(dataset_dir))
    return out


def _episode_images(cams: dict, eid: str, g: pl.DataFrame) -> dict[str, np.ndarray]:
    images = {}
    ep = int(g["episode_index"][0])
    fidx = g["frame_index"].to_numpy().astype(np.int64)
    for cam, (frames, rows) in cams.items():
        if ep not in rows or fidx.max() >= rows[ep][1]:
            raise TrainingDataError(f"episode {eid!r}: camera {cam!r} has no frame "
                                    f"{int(fidx.max())} in the raw dataset's video")
        images[cam] = np.asarray(frames[rows[ep][0] + fidx])
    return images


def _source_episodes(cfg: Config, root: DataRoot, source: str, ids: list[str],
                     cameras: list[str] = (), image_size: int = 96
                     ) -> tuple[list[EpisodeArrays], dict[str, list[int]], list[str]]:
    path = root.canonical_frames(source)
    if not path.is_file():
        raise TrainingDataError(f"{path}: not found; materialize canonical_episodes for "
                                f"{source!r}")
    frames = pl.read_parquet(path).filter(pl.col("episode_id").is_in(ids))
    state_cols, action_cols = _columns(cfg, source, frames.columns)
    dataset_dir = _dataset_dir(root, source)
    env = environment_state(dataset_dir)
    cams = _camera_frames(root, dataset_dir, list(cameras), image_size) if cameras else {}
    env_width = 0
    if env is not None:
        env_width = int(np.prod(env["env"].dtype.shape)) if env.height else 0
        frames = frames.join(env, on=["episode_index", "frame_index"], how="left")
    by_id = {k[0]: g.sort("frame_index") for k, g in frames.group_by("episode_id")}
    episodes = [_episode(by_id, eid, path, state_cols, action_cols, env is not None, cams)
                for eid in ids]
    names = [c.removeprefix("action.") for c in action_cols]
    return episodes, _layout(frames, state_cols, env_width), names


def _episode(by_id: dict, eid: str, path: Path, state_cols, action_cols, has_env: bool,
             cams: dict | None = None) -> EpisodeArrays:
    g = by_id.get(eid)
    if g is None:
        raise TrainingDataError(f"episode {eid!r}: in the mixture manifest but not in {path}")
    state = _stack(g, state_cols)
    if has_env:
        if g["env"].null_count():
            raise TrainingDataError(f"episode {eid!r}: field {ENV_STATE} missing for "
                                    f"{g['env'].null_count()} frame(s) of the raw dataset")
        state = np.concatenate([state, _stack(g, ["env"])], axis=1)
    images = _episode_images(cams, eid, g) if cams else {}
    return EpisodeArrays(eid, state, _stack(g, action_cols), images)


def build_training_set(data_root: str | os.PathLike[str], cfg: Config, ratio: str,
                       source: str | None = None, cameras: list[str] = (),
                       image_size: int = 96) -> TrainingSet:
    """The TrainingSet of mixture ``ratio`` (optionally one ``source`` of it). Every source
    of a policy must share state/action widths (one field map): train the others apart.
    ``cameras`` (camera path): attach each episode's frames of these cameras at
    ``image_size`` px from the content-hashed frame cache (decoded once)."""
    from finevla_pipeline.mixtures import load_manifest

    manifest = load_manifest(data_root, ratio)
    if source is not None:
        manifest = manifest.filter(pl.col("source") == source)
    if manifest.height == 0:
        raise TrainingDataError(f"mixture {ratio!r}: no manifest rows"
                                + (f" for source {source!r}" if source else ""))
    root = DataRoot(Path(data_root))
    episodes, layouts, names = [], {}, {}
    for src in manifest["source"].unique(maintain_order=True).to_list():
        ids = manifest.filter(pl.col("source") == src)["episode_id"].unique(
            maintain_order=True).to_list()
        eps, layouts[src], names[src] = _source_episodes(cfg, root, src, ids, cameras,
                                                         image_size)
        episodes += eps
    if len({(e.state.shape[1], e.action.shape[1]) for e in episodes}) > 1:
        raise TrainingDataError(f"mixture {ratio!r}: sources {sorted(layouts)} have different "
                                "state/action widths; train one source per policy "
                                "(train.sources, or source=)")
    pos = {e.episode_id: i for i, e in enumerate(episodes)}
    rows = [ManifestRow(pos[r["episode_id"]], r["instruction"], float(r["weight"]),
                        r["instruction_kind"]) for r in manifest.iter_rows(named=True)]
    first = next(iter(layouts))
    return TrainingSet(episodes, rows, layouts[first], names[first], "+".join(layouts))


def policy_dir(data_root: str | os.PathLike[str], ratio: str, head: str) -> Path:
    from finevla_pipeline.mixtures.ratios import parse_ratio
    from finevla_policy.heads import head_names

    if head not in head_names():
        raise ValueError(f"unknown head {head!r}; registered heads: {head_names()}")
    return Path(data_root) / "policies" / parse_ratio(ratio).key / head


def policy_overrides(cameras: list[str], encoder: str, size: int) -> dict:
    """The camera options of the CLI / run config that were given (empty: the preset's)."""
    out: dict = {"cameras": list(cameras)} if cameras else {}
    if encoder:
        out["image_encoder"] = encoder
    if size:
        out["image_size"] = size
    return out


def replicate_dir(tree: str | os.PathLike[str], ratio: str, head: str, seed: int,
                  seeds: list[int]) -> Path:
    """Where trainer seed ``seed`` of (``ratio``, ``head``) lives in ``tree`` (the data
    root's ``policies`` or ``eval``): ``<tree>/<ratio>/<head>`` for the first of ``seeds``
    (the primary checkpoint: a one-seed sweep's layout), else
    ``<tree>/<ratio>/seeds/<seed>/<head>`` (a sibling, not a subfolder: a checkpoint or an
    evaluation folder is swapped in whole)."""
    base = Path(tree) / ratio
    return base / head if seeds and seed == seeds[0] else base / "seeds" / str(int(seed)) / head


def replicate_dirs(tree: str | os.PathLike[str], ratio: str, head: str,
                   seeds: list[int]) -> list[tuple[int, Path]]:
    """``(seed, dir)`` of every trainer seed of (``ratio``, ``head``), the primary first."""
    return [(k, replicate_dir(tree, ratio, head, k, seeds)) for k in seeds]


def trainer_seed(ckpt: str | os.PathLike[str]) -> int | None:
    """The trainer seed recorded in a checkpoint folder's ``config.json`` (None without one)."""
    p = Path(ckpt) / "config.json"
    if not p.is_file():
        return None
    seed = (json.loads(p.read_text()).get("train") or {}).get("seed")
    return None if seed is None else int(seed)


def check_trainer_seed(ckpt: str | os.PathLike[str], seed: int) -> None:
    """A checkpoint folder that holds another seed's run is an error, not a replicate: the
    first of ``train.seeds`` decides which run lives in ``policies/<ratio>/<head>/``."""
    got = trainer_seed(ckpt)
    if got is not None and got != seed:
        raise ValueError(f"{ckpt}: holds the run of trainer seed {got}, but train.seeds puts "
                         f"seed {seed} here (the first of train.seeds is the primary, in "
                         "policies/<ratio>/<head>/); reorder train.seeds or move the folder")


def train_mixture_policy(cfg: Config, ratio: str, head: str, preset_name: str = "cpu", *,
                         seed: int | None = None, policy: dict | None = None,
                         train: dict | None = None, resume: bool = False,
                         progress: bool = True, training_set=None):
    """Train ``policies/<ratio>/<head>/`` on mixture ``ratio`` with a preset (+ overrides).
    ``seed``: the trainer seed (default the first of ``train.seeds``); a seed other than the
    first writes ``policies/<ratio>/seeds/<seed>/<head>/`` (:func:`replicate_dir`).
    ``training_set``: a TrainingSet already built for this ratio and camera path (the asset
    reuses one across seeds). Shared by the ``policy_checkpoints`` asset and
    ``finevla train``. Returns ``(TrainResult, TrainingSet)``."""
    from finevla_policy.config import preset
    from finevla_policy.train import train_policy

    seeds = cfg.train.trainer_seeds
    seed = seeds[0] if seed is None else int(seed)
    key = policy_dir(cfg.root, ratio, head).parent.name  # validated, normalised ratio key
    out = replicate_dir(Path(cfg.root) / "policies", key, head, seed, seeds)
    if resume:
        check_trainer_seed(out, seed)
    pcfg, tcfg = preset(preset_name, head, policy, {**(train or {}), "seed": seed})
    ts = training_set or build_training_set(cfg.root, cfg, ratio, cameras=pcfg.cameras,
                                            image_size=pcfg.image_size)
    root = DataRoot(cfg.root)
    res = train_policy(ts, out, pcfg, tcfg, root.cache_dir("text"),
                       resume=resume and (out / "train_state.pt").is_file(), progress=progress,
                       image_cache_dir=root.cache_dir("image_features"))
    return res, ts
