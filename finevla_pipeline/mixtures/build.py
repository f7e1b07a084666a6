"""Build, write and load ``<data_root>/mixtures/<ratio>/``:

- ``manifest.parquet``: one row per candidate draw (:data:`manifest.MANIFEST_SCHEMA`; the
  contract columns episode_id, source, instruction_kind, instruction, weight first);
- ``episodes.parquet``: every episode of the training sources with why it is excluded
  (quality gate, held out, bench split) or null when it is in the mixture;
- ``stats.json``: counts, exclusions, instruction lengths (:mod:`stats`) and the check.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import polars as pl

from finevla_pipeline.config import Config
from finevla_pipeline.mixtures.manifest import build_manifest
from finevla_pipeline.mixtures.pool import episode_pool
from finevla_pipeline.mixtures.ratios import parse_ratio
from finevla_pipeline.mixtures.sampling import FractionCheck, check_fraction
from finevla_pipeline.mixtures.stats import mixture_stats
from finevla_pipeline.storage import atomic_dir, write_json, write_parquet


def mixture_dir(data_root: str | os.PathLike[str], ratio: str) -> Path:
    return Path(data_root) / "mixtures" / parse_ratio(ratio).key


def manifest_path(data_root: str | os.PathLike[str], ratio: str) -> Path:
    return mixture_dir(data_root, ratio) / "manifest.parquet"


def load_manifest(data_root: str | os.PathLike[str], ratio: str) -> pl.DataFrame:
    """The manifest of ``ratio`` (contract: episode_id, source, instruction_kind,
    instruction, weight, plus episode_index, length, has_fg, fg_provenance)."""
    path = manifest_path(data_root, ratio)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: not found; materialize training_mixtures for "
                                f"partition {ratio!r} first (or `finevla mixtures build "
                                f"--ratio {ratio}`)")
    return pl.read_parquet(path)


def load_stats(data_root: str | os.PathLike[str], ratio: str) -> dict[str, Any]:
    import json

    path = mixture_dir(data_root, ratio) / "stats.json"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: not found; materialize training_mixtures for "
                                f"partition {ratio!r} first")
    return json.loads(path.read_text())


@dataclass(frozen=True)
class Mixture:
    """A built mixture: its manifest, the episode pool it came from, stats and check."""

    ratio: str
    manifest: pl.DataFrame
    pool: pl.DataFrame
    stats: dict[str, Any]
    check: FractionCheck


def build_mixture(cfg: Config, ratio_key: str) -> Mixture:
    """Build (without writing) the mixture of ``ratio_key`` from the config's inputs."""
    ratio = parse_ratio(ratio_key)
    train = cfg.train
    pool = episode_pool(cfg, need_fg=ratio.needs_fg)
    manifest = build_manifest(pool, ratio, train.mode, train.fg_set)
    check = check_fraction(manifest, ratio, train.mode, train.seed, train.epoch_draws)
    meta = {"ratio": ratio.key, "fg": ratio.fg, "raw": ratio.raw,
            "fg_fraction": ratio.fg_fraction, "mode": train.mode, "fg_set": train.fg_set,
            "seed": train.seed, "sources": [s.name for s in cfg.train_sources()],
            "held_out": train.held_out.model_dump(),
            "bench_split": train.bench_split.model_dump()}
    stats = mixture_stats(manifest, pool, meta)
    stats["check"] = check.as_metadata() | {"passed": check.passed}
    return Mixture(ratio.key, manifest, pool, stats, check)


def write_mixture(cfg: Config, ratio_key: str) -> tuple[Mixture, Path]:
    """Build and write ``mixtures/<ratio>/`` atomically (the directory is swapped in)."""
    mix = build_mixture(cfg, ratio_key)
    out = mixture_dir(cfg.root, mix.ratio)
    with atomic_dir(out) as tmp:
        write_parquet(mix.manifest, tmp / "manifest.parquet")
        write_parquet(mix.pool, tmp / "episodes.parquet")
        write_json(mix.stats, tmp / "stats.json")
    return mix, out
