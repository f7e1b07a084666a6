"""Dedupe assets (per source partition): DTW matrices, clusters, representatives.

- ``dtw_distances``: ``dtw/<source>/<task_id>.npz`` per task + ``index.parquet``.
- ``trajectory_clusters``: ``clusters/<source>.parquet``, every kept episode with its cluster,
  medoid distance, quality, representative flag and distances to the representatives; the
  clustering figures of the largest tasks under ``plots/<source>/``.
- ``representatives``: ``reps/<source>.parquet``, the ranked members with the selection.

Bodies are thin: the work is in ``finevla_pipeline.dedupe``.
"""


import base64
from pathlib import Path

import dagster as dg
import numpy as np
import polars as pl

from finevla_pipeline.assets.common import FineVLAResource, md_preview, source_partitions, timed
from finevla_pipeline.config import Config, SourceConfig
from finevla_pipeline.dedupe.pipeline import (
    cluster_tasks,
    compute_task_matrices,
    read_matrices,
    source_facts,
    write_matrices,
)
from finevla_pipeline.storage import DataRoot, write_parquet

REPS_COLUMNS = ["episode_id", "episode_index", "task", "task_id", "cluster", "cluster_index",
                "rank", "medoid_distance", "quality", "is_representative", "cluster_size",
                "nearest_rep_id", "dist_to_rep"]


def _partition(context: dg.AssetExecutionContext, finevla: FineVLAResource
               ) -> tuple[Config, DataRoot, SourceConfig]:
    """The config, the data root and the partition's source."""
    cfg, root = finevla.config_and_root()
    return cfg, root, cfg.source(context.partition_key)


def _require(path: Path, hint: str) -> Path:
    if not path.is_file():
        raise FileNotFoundError(f"{path}: not found; materialize {hint} first")
    return path


def _canonical(root: DataRoot, source: str, frames: bool = True
               ) -> tuple[pl.DataFrame | None, pl.DataFrame]:
    """Canonical frames (None unless ``frames``) and episodes; both files must exist."""
    hint = f"canonical_episodes for partition {source!r}"
    fp = _require(root.canonical_frames(source), hint)
    ep = _require(root.canonical_episodes(source), hint)
    return (pl.read_parquet(fp) if frames else None), pl.read_parquet(ep)


@dg.asset(partitions_def=source_partitions, group_name="dedupe", kinds={"numba", "numpy"},
          deps=[dg.AssetKey("canonical_episodes")],
          # one DTW step per Dask worker at a time (it uses all the worker's cores)
          op_tags={"dagster-dask/resource_requirements": {"dtw": 1}},
          description="Path-length-normalised DTW matrix per task (SPEC §3).")
def dtw_distances(context: dg.AssetExecutionContext, finevla: FineVLAResource
                  ) -> dg.MaterializeResult:
    cfg, root, src = _partition(context, finevla)
    frames, episodes = _canonical(root, src.name)
    with timed() as t:
        mats = compute_task_matrices(frames, episodes, cfg.field_map(src), cfg.dtw,
                                     log=context.log.info)
        write_matrices(root.dtw_dir(src.name), mats)
    cells = sum(m.cells for m in mats)
    dtw_s = sum(m.seconds for m in mats)
    table = pl.DataFrame({"task_id": [m.task_id for m in mats],
                          "episodes": [len(m.episode_ids) for m in mats],
                          "Mcells": [round(m.cells / 1e6, 2) for m in mats],
                          "seconds": [m.seconds for m in mats]},
                         schema={"task_id": pl.String, "episodes": pl.Int64,
                                 "Mcells": pl.Float64, "seconds": pl.Float64})
    return dg.MaterializeResult(metadata={
        "tasks": len(mats), "episodes": sum(len(m.episode_ids) for m in mats),
        "cells": cells, "Mcell_per_s": round(cells / dtw_s / 1e6, 1) if dtw_s > 0 else 0.0,
        "seconds": t["seconds"], "dir": dg.MetadataValue.path(str(root.dtw_dir(src.name))),
        "largest_tasks": md_preview(table.sort("episodes", descending=True)),
    })


def _figure_md(paths: list[tuple[str, str]]) -> dg.MetadataValue:
    parts = []
    for title, path in paths:
        with open(path, "rb") as f:
            b64 = base64.b64encode(f.read()).decode()
        parts.append(f"**{title}**\n\n![{title}](data:image/png;base64,{b64})")
    return dg.MetadataValue.md("\n\n".join(parts) or "_(no tasks)_")


@dg.asset(partitions_def=source_partitions, group_name="dedupe", kinds={"scipy", "parquet"},
          deps=[dtw_distances],
          description="Average-linkage clusters per task: the largest relative gap, then "
                      "nested cuts inside each cluster (dtw.cut: nested | paper), then a "
                      "split by the members' own signal facts (dtw.split_facts).")
def trajectory_clusters(context: dg.AssetExecutionContext, finevla: FineVLAResource
                        ) -> dg.MaterializeResult:
    # matplotlib + scikit-learn take ~1.5 s to import: only this asset needs them
    from finevla_pipeline.dedupe.plots import write_cluster_figure

    cfg, root, src = _partition(context, finevla)
    _, episodes = _canonical(root, src.name, frames=False)  # the frames are not needed here
    mats = read_matrices(root.dtw_dir(src.name))
    with timed() as t:
        facts = (source_facts(cfg, src, {e for m in mats for e in m.episode_ids})
                 if cfg.dtw.split_facts else None)
        members, summary = cluster_tasks(mats, episodes, spec=cfg.dtw, facts_of=facts)
        path = write_parquet(members, root.clusters(src.name))
        figures = []
        for tm in sorted(mats, key=lambda m: (-len(m.episode_ids), m.task_id))[
                :cfg.dtw.plots_top_tasks]:
            sub = members.filter(pl.col("task_id") == tm.task_id)
            pos = {e: i for i, e in enumerate(tm.episode_ids)}
            labels = np.zeros(len(pos), np.int64)
            is_rep = np.zeros(len(pos), bool)
            for r in sub.iter_rows(named=True):
                labels[pos[r["episode_id"]]] = r["cluster_index"]
                is_rep[pos[r["episode_id"]]] = r["is_representative"]
            png = root.plots_dir(src.name) / f"clusters_{tm.task_id}.png"
            write_cluster_figure(png, tm.distances, labels, is_rep,
                                 f"{tm.task} (N={len(pos)}, k={int(labels.max()) + 1})")
            figures.append((tm.task_id, str(png)))
    for s in summary:
        context.log.info(f"{s['task_id']}: n={s['n']} k={s['k']} (DTW alone: {s['k_dtw']}, "
                         f"paper cut: {s['k_paper']}) sizes={s['sizes']} ({s['rule']})")
    return dg.MaterializeResult(metadata={
        "tasks": len(summary), "episodes": members.height,
        "clusters": int(members.select(pl.col("cluster").n_unique()).item())
        if members.height else 0,
        "cut": cfg.dtw.cut,
        "k_per_task": {s["task_id"]: s["k"] for s in summary},
        "k_per_task_paper_cut": {s["task_id"]: s["k_paper"] for s in summary},
        "k_per_task_dtw_only": {s["task_id"]: s["k_dtw"] for s in summary},
        "split_facts": list(cfg.dtw.split_facts),
        "cluster_sizes": {s["task_id"]: s["sizes"] for s in summary},
        "path": dg.MetadataValue.path(str(path)),
        "plots": [p for _, p in figures], "figures": _figure_md(figures),
        "seconds": t["seconds"], "preview": md_preview(members.drop("task")),
    })


@dg.asset(partitions_def=source_partitions, group_name="dedupe", kinds={"parquet"},
          deps=[trajectory_clusters],
          description="2-3 representatives per cluster (1 for a singleton), ranked.")
def representatives(context: dg.AssetExecutionContext, finevla: FineVLAResource
                    ) -> dg.MaterializeResult:
    _, root, src = _partition(context, finevla)
    cpath = _require(root.clusters(src.name), "trajectory_clusters")
    with timed() as t:
        members = pl.read_parquet(cpath)
        reps = members.select(REPS_COLUMNS).sort("task_id", "cluster_index", "rank")
        path = write_parquet(reps, root.reps(src.name))
    n_rep = int(reps["is_representative"].sum()) if reps.height else 0
    ratio = n_rep / reps.height if reps.height else 0.0
    context.log.info(f"{src.name}: {n_rep} representatives of {reps.height} episodes "
                     f"({100 * ratio:.2f}%; paper: 4.85%)")
    per_task = (reps.group_by("task_id").agg(pl.col("cluster").n_unique().alias("k"),
                                             pl.len().alias("episodes"),
                                             pl.col("is_representative").sum().alias("reps"))
                .sort("task_id")) if reps.height else pl.DataFrame()
    return dg.MaterializeResult(metadata={
        "representatives": n_rep, "episodes": reps.height,
        "reduction_ratio": round(ratio, 4), "paper_reduction_ratio": 0.0485,
        "k_per_task": {r["task_id"]: r["k"] for r in per_task.iter_rows(named=True)}
        if per_task.height else {},
        "cluster_sizes": {r["cluster"]: r["cluster_size"] for r in
                          reps.unique("cluster").sort("cluster").iter_rows(named=True)}
        if reps.height else {},
        "path": dg.MetadataValue.path(str(path)), "seconds": t["seconds"],
        "preview": md_preview(reps.filter(pl.col("is_representative")).drop("task")),
    })


ASSETS = [dtw_distances, trajectory_clusters, representatives]
CHECKS: list = []
SENSORS: list = []
