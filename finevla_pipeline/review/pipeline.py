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
    """Import the source's drafts; for a simulated source, let the sim oracle review them
    (its decisions of another oracle version are reopened first, so they get the current
    draft and are reviewed again)."""
    sim = src.format == "maniskill"
    reopened = oracle.reopen_stale(store, src.name) if sim else 0
    rep: ImportReport = import_drafts(store, DataRoot(cfg.root), src.name)
    out: dict[str, Any] = rep.as_dict()
    if sim:
        orc = oracle.review_source(store, src.name, src.format, dataset_dir(cfg, src))
        orc.reopened += reopened
        out["oracle"] = orc.__dict__
    return out


def build_verified(store: ReviewStore, cfg: Config, src: SourceConfig) -> pl.DataFrame:
    return build_verified_report(store, cfg, src)[0]


def build_verified_report(store: ReviewStore, cfg: Config, src: SourceConfig
                          ) -> tuple[pl.DataFrame, dict[str, Any]]:
    """The verified table (propagation through the facts gate, ``review.gate``) and what the
    gate refused; refused members become review items (the sim oracle reviews them)."""
    from finevla_pipeline.review.gate import gated_verified

    ddir = dataset_dir(cfg, src)
    review = (lambda: oracle.review_source(store, src.name, src.format, ddir)) \
        if src.format == "maniskill" else None
    return gated_verified(store, cfg, src, ddir, review)


def export_dir(cfg: Config, source: str) -> Path:
    return Path(cfg.root) / "export" / source
