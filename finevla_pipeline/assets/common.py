"""Shared pieces of the Dagster assets: the config resource and the source partitions.

Asset modules in this package each expose ``ASSETS``, ``CHECKS`` and ``SENSORS`` lists;
``finevla_pipeline.definitions`` collects them. Asset bodies stay thin: they load inputs,
call library code, write outputs through ``finevla_pipeline.storage`` and return
``MaterializeResult(metadata=...)``.
"""

from __future__ import annotations

import atexit
import functools
import gc
import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import dagster as dg
import polars as pl

from finevla_pipeline.config import Config, SourceConfig, config_path_from_env, load_config
from finevla_pipeline.storage import DataRoot


@functools.cache
def code_location_config() -> Config:
    """The config the code location's static partitions are built from (sources, bench
    models), loaded once per process (lenient: a bad source is set aside, not fatal)."""
    return load_config(strict=False)


def _source_names() -> list[str]:
    """Every source's name; a source with a bad entry is still a partition (it fails when
    materialized, naming the problem), so one typo does not take the others down."""
    try:
        return code_location_config().partition_names
    except Exception as err:  # surfaced when the code location loads
        raise RuntimeError(f"cannot build source partitions: {err}") from err


@functools.cache
def source_partitions_def() -> dg.StaticPartitionsDefinition:
    """The per-source partitions (one per ``sources[].name``), built on first use: importing
    this module reads no config; an asset module's ``source_partitions`` does."""
    return dg.StaticPartitionsDefinition(_source_names())


def __getattr__(name: str) -> Any:
    """``source_partitions`` is :func:`source_partitions_def` (lazy, PEP 562)."""
    if name == "source_partitions":
        return source_partitions_def()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


@functools.cache
def freeze_gc_at_exit() -> None:
    """Once per process: at exit, move every live object to the collector's permanent
    generation before the interpreter tears down. A process that imported LeRobot (torch,
    torchvision, datasets) otherwise spends seconds in the final garbage collections after
    the run is over (measured: 4.3 s -> 0.8 s for ``import lerobot.datasets.lerobot_dataset``
    then exit; 10-15 s of a loaded machine's ``dagster job execute`` tail). Objects are still
    freed by reference counting; only cyclic garbage is left to the OS, as at any exit."""
    atexit.register(gc.freeze)


class FineVLAResource(dg.ConfigurableResource):
    """Gives assets the validated config and the data-root layout."""

    config_path: str = ""  # empty: $FINEVLA_CONFIG or the repository's finevla.yaml

    def setup_for_execution(self, context: dg.InitResourceContext) -> None:
        freeze_gc_at_exit()  # the process running the steps exits promptly after the run

    def config(self) -> Config:
        """The config; a source with a bad entry raises its error only when asked for."""
        return load_config(self.config_path or config_path_from_env(), strict=False)

    def source(self, name: str) -> SourceConfig:
        return self.config().source(name)

    def root(self) -> DataRoot:
        return DataRoot(self.config().root)

    def config_and_root(self) -> tuple[Config, DataRoot]:
        """Both from one load of the config file (``root()`` alone loads it again)."""
        cfg = self.config()
        return cfg, DataRoot(cfg.root)


@contextmanager
def timed() -> Iterator[dict[str, float]]:
    """``with timed() as t: ...`` then ``t["seconds"]``."""
    out: dict[str, float] = {}
    t0 = time.perf_counter()
    try:
        yield out
    finally:
        out["seconds"] = round(time.perf_counter() - t0, 3)


def md_preview(df: pl.DataFrame, rows: int = 10) -> dg.MetadataValue:
    """A markdown table of the first rows (list columns shortened)."""
    if df.height == 0:
        return dg.MetadataValue.md("_(empty)_")
    head = df.head(rows)
    cols = head.columns
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for row in head.iter_rows():
        cells = []
        for v in row:
            s = str(v)
            cells.append((s[:40] + "…") if len(s) > 41 else s)
        lines.append("| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |")
    return dg.MetadataValue.md("\n".join(lines))


def counts_by(df: pl.DataFrame, col: str) -> dict[str, Any]:
    if df.height == 0 or col not in df.columns:
        return {}
    return {str(k): int(v) for k, v in df.group_by(col).len().sort(col).iter_rows()}
