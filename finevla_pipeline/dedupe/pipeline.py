"""Per-task DTW matrices of one source: computing them and the ``dtw/<source>/`` files.

``dtw/<source>/<task_id>.npz`` holds ``distances`` (N×N float64, path-length normalised),
``episode_ids`` (N, str), ``task`` and ``task_id`` (0-d str) and ``lengths`` (N, int64);
``dtw/<source>/index.parquet`` lists the tasks. The npz archive is written with fixed zip
timestamps, so the same inputs give byte-identical files.
"""

from __future__ import annotations

import io
import time
import zipfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

from finevla_pipeline.config import DTWSpec, FieldMap
from finevla_pipeline.dedupe.cluster import ClusterSpec, cluster_matrix
from finevla_pipeline.dedupe.dtw import distance_matrix
from finevla_pipeline.dedupe.representatives import MEMBER_SCHEMA, member_table, quality_scores
from finevla_pipeline.dedupe.sequences import task_sequences
from finevla_pipeline.storage import atomic_dir


@dataclass(frozen=True)
class TaskMatrix:
    task: str
    task_id: str
    episode_ids: tuple[str, ...]
    lengths: np.ndarray
    distances: np.ndarray
    seconds: float = 0.0

    @property
    def cells(self) -> int:
        L = self.lengths.astype(np.int64)
        return int((L.sum() ** 2 - (L**2).sum()) // 2)


def compute_task_matrices(frames_df: pl.DataFrame, episodes_df: pl.DataFrame,
                          field_map: FieldMap, spec: DTWSpec,
                          log: Callable[[str], None] | None = None) -> list[TaskMatrix]:
    tasks = task_sequences(frames_df, episodes_df, field_map, spec)
    out = []
    for n, ts in enumerate(tasks, 1):
        t0 = time.perf_counter()
        M = distance_matrix(list(ts.seqs), ts.cost, threads=spec.threads)
        tm = TaskMatrix(ts.task, ts.task_id, ts.episode_ids,
                        np.asarray([len(s) for s in ts.seqs], np.int64), M,
                        round(time.perf_counter() - t0, 3))
        out.append(tm)
        if log:
            log(f"dtw task {n}/{len(tasks)} {ts.task_id}: {len(ts.seqs)} episodes, "
                f"{tm.cells / 1e6:.1f} Mcells in {tm.seconds:.2f}s")
    return out


def _npz_bytes(arrays: dict[str, np.ndarray]) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for name, arr in arrays.items():
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            b = io.BytesIO()
            np.lib.format.write_array(b, np.asarray(arr), allow_pickle=False)
            zf.writestr(info, b.getvalue())
    return buf.getvalue()


def write_matrices(directory: Path, matrices: list[TaskMatrix]) -> list[Path]:
    """Replace ``directory`` atomically with one npz per task plus ``index.parquet``."""
    names = []
    with atomic_dir(directory) as tmp:
        for tm in matrices:
            (tmp / f"{tm.task_id}.npz").write_bytes(_npz_bytes({
                "distances": tm.distances, "episode_ids": np.asarray(tm.episode_ids, dtype=str),
                "task": np.asarray(tm.task), "task_id": np.asarray(tm.task_id),
                "lengths": tm.lengths}))
            names.append(f"{tm.task_id}.npz")
        pl.DataFrame({
            "task_id": [t.task_id for t in matrices], "task": [t.task for t in matrices],
            "n_episodes": [len(t.episode_ids) for t in matrices],
            "cells": [t.cells for t in matrices], "file": names,
        }, schema={"task_id": pl.String, "task": pl.String, "n_episodes": pl.Int64,
                   "cells": pl.Int64, "file": pl.String}).write_parquet(tmp / "index.parquet")
    return [directory / n for n in names]


def read_matrix(path: Path) -> TaskMatrix:
    with np.load(path, allow_pickle=False) as z:
        return TaskMatrix(str(z["task"]), str(z["task_id"]),
                          tuple(str(e) for e in z["episode_ids"]), z["lengths"],
                          z["distances"])


def read_matrices(directory: Path) -> list[TaskMatrix]:
    if not directory.is_dir():
        raise FileNotFoundError(f"{directory}: no DTW matrices; materialize dtw_distances first")
    return [read_matrix(p) for p in sorted(directory.glob("*.npz"))]


def cluster_spec(spec: DTWSpec | None) -> ClusterSpec:
    if spec is None:
        return ClusterSpec()
    return ClusterSpec(cut=spec.cut, nested_gap=spec.nested_gap, min_size=spec.min_cluster_size,
                       nested_min_height=spec.nested_min_height,
                       split_facts=bool(spec.split_facts),
                       merge_uniform=spec.merge_same_facts)


FACTOR_NAMES = ("target", "arm", "approach", "rotation", "tilt", "base", "zone", "retry")
SIDED_ONLY = ("zone",)  # factors keyed only for a sided arm (see fact_key)


def fact_key(facts: Any, factors: Sequence[str], zone_any_arm: bool = False) -> str | None:
    """The clustering key of one episode's signal facts (``review.label_facts.Facts``, or a
    string saying why there are none -> None): ``"factor=value; ..."`` over ``factors``,
    unknown factors left out.

    The carry side (``zone``) enters only for a sided arm (``left``/``right``): a left arm
    carrying into the right zone is a different strategy the instruction names, while the
    lateral carry of a single arm follows where the scene put the object (the Color and
    Stack cubes' order is random per scene), which the propagation gate still checks
    member by member (``zone_any_arm`` keys it for every arm: the bench's comparison)."""
    if facts is None or isinstance(facts, str):
        return None
    arm = getattr(facts, "arm", None)
    parts = []
    for f in factors:
        v = getattr(facts, f, None)
        if v is None or (f in SIDED_ONLY and arm in (None, "main") and not zone_any_arm):
            continue
        parts.append(f"{f}={v}")
    return "; ".join(parts)


FactsOf = Callable[[str], Any]  # episode id -> its signal facts (or why there are none)


def cluster_tasks(matrices: list[TaskMatrix], episodes_df: pl.DataFrame,
                  large_from: int = 10, spec: DTWSpec | None = None,
                  facts_of: FactsOf | None = None) -> tuple[pl.DataFrame, list[dict]]:
    """Member table of every task (MEMBER_SCHEMA) and a per-task summary; the summary also
    gives k under the SPEC's paper cut on the same matrix (``k_paper``) and, with
    ``facts_of``, k before the split by signal facts (``k_dtw``)."""
    cspec = cluster_spec(spec)
    factors = tuple(spec.split_facts) if spec is not None else FACTOR_NAMES
    by_id = {r["episode_id"]: r for r in episodes_df.to_dicts()}
    frames, summary = [], []
    for tm in matrices:
        rows = [by_id.get(e, {}) for e in tm.episode_ids]
        keys = ([fact_key(facts_of(e), factors) for e in tm.episode_ids]
                if facts_of is not None and cspec.split_facts else None)
        full = ([fact_key(facts_of(e), FACTOR_NAMES, zone_any_arm=True)
                 for e in tm.episode_ids] if facts_of is not None else None)
        cl = cluster_matrix(tm.distances, cspec, keys)
        k_dtw = cluster_matrix(tm.distances, cspec).k if keys is not None else cl.k
        k_paper = cluster_matrix(tm.distances, ClusterSpec(cut="paper")).k
        df = member_table(tm.task, tm.task_id, list(tm.episode_ids), tm.distances, cl,
                          quality_scores(rows), large_from, keys, full)
        frames.append(df)
        sizes = np.bincount(cl.labels).tolist()
        summary.append({"task_id": tm.task_id, "task": tm.task, "n": len(tm.episode_ids),
                        "k": cl.k, "k_dtw": k_dtw, "k_paper": k_paper, "sizes": sizes,
                        "rule": cl.rule, "representatives": int(df["is_representative"].sum())})
    if not frames:
        return pl.DataFrame(schema=MEMBER_SCHEMA), summary
    return pl.concat(frames).sort("task_id", "cluster_index", "rank"), summary


def source_facts(cfg: Any, src: Any, episode_ids: set[str]) -> FactsOf:
    """The propagation gate's signal facts of a source's episodes (``review.gate``: the
    signal annotator on each episode's canonical frames, plus the sim's privileged object
    record for a ``maniskill`` source), as a lookup by episode id."""
    from finevla_pipeline.review.gate import source_gate  # heavy: only when splitting
    from finevla_pipeline.review.pipeline import dataset_dir

    gate = source_gate(cfg, src, dataset_dir(cfg, src))
    gate.prefetch(episode_ids)  # one read of the frames
    return gate.facts
