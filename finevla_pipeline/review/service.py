"""Config-level operations shared by the CLI and the Dagster assets (thin wrappers that
resolve the data-root paths of one source and call the library functions)."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import polars as pl

from finevla_pipeline.config import Config, SourceConfig
from finevla_pipeline.review import oracle
from finevla_pipeline.review.importer import ImportReport, import_drafts, raw_info
from finevla_pipeline.review.propagate import verified_table
from finevla_pipeline.review.store import ReviewStore
from finevla_pipeline.storage import DataRoot


def open_store(cfg: Config, url: str | None = None) -> ReviewStore:
    if url:
        return ReviewStore(url, lease_minutes=cfg.review.lease_minutes)
    return ReviewStore.from_config(cfg)


@contextlib.contextmanager
def store_session(cfg: Config, url: str | None = None) -> Iterator[ReviewStore]:
    """``with store_session(cfg) as store: ...``; the engine is disposed afterwards."""
    store = open_store(cfg, url)
    try:
        yield store
    finally:
        store.dispose()


def dataset_dir(cfg: Config, src: SourceConfig) -> Path:
    """The LeRobot v3.0 dataset of a source, as recorded by ingest (raw index)."""
    root = DataRoot(cfg.root)
    dirs = {v["dataset_dir"] for v in raw_info(root, src.name).values() if v["dataset_dir"]}
    if len(dirs) == 1:
        return Path(dirs.pop())
    return root.raw_dataset_dir(src.name)


def import_source(store: ReviewStore, cfg: Config, src: SourceConfig) -> dict[str, Any]:
    """Import the source's drafts; for a simulated source, let the sim oracle review them."""
    rep: ImportReport = import_drafts(store, DataRoot(cfg.root), src.name)
    out: dict[str, Any] = rep.as_dict()
    if src.format == "maniskill":
        orc = oracle.review_source(store, src.name, src.format, dataset_dir(cfg, src))
        out["oracle"] = orc.__dict__
    return out


def build_verified(store: ReviewStore, cfg: Config, src: SourceConfig) -> pl.DataFrame:
    root = DataRoot(cfg.root)
    approved = store.decided(src.name, "approved")
    decided = {it.episode_id for it in approved} | {
        it.episode_id for it in store.decided(src.name, "rejected")}
    return verified_table(approved, decided, root.clusters(src.name), src.propagate_max_distance)


def export_dir(cfg: Config, source: str) -> Path:
    return Path(cfg.root) / "export" / source
