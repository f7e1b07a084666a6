"""Write a mixture as a LeRobot v3.0 dataset that ``LeRobotDataset`` and ``lerobot-train``
read unchanged.

Each manifest row (an episode with one instruction) becomes ``copies`` episodes of the
export whose ``task`` is the row's instruction. ``lerobot-train`` draws frames uniformly,
so the copies are chosen to make each row's share of the exported *frames* match its draw
weight: ``copies ∝ weight / length`` (rounded; the achieved FG frame fraction is in the
returned summary and in ``meta/finevla_mixture.json``).

Nothing is re-encoded: the source's video files are hard-linked (symlinked across file
systems) into the export under the same ``videos/<key>/chunk-XXX/file-YYY.mp4`` names, and
every exported episode points at its source segment (``videos/<key>/from_timestamp`` ..
``to_timestamp``), which is how LeRobot v3.0 addresses episodes inside shared files. The
frames (state, action, ...) are copied with new ``episode_index``/``index``/``task_index``.
Per-episode stats are the source's; ``meta/stats.json`` is their aggregate over the copies.
Two string features are added per frame: ``instruction_kind`` (fg | raw) and
``source_episode_id``; ``raw_task`` keeps the original task.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

from finevla_pipeline.storage import atomic_dir

STRING_FEATURES = ("instruction_kind", "source_episode_id", "raw_task")
_STRING = {"dtype": "string", "shape": [1], "names": None}
INDEX_COLUMNS = ("episode_index", "index", "task_index")


@dataclass(frozen=True)
class ExportSummary:
    episodes: int
    frames: int
    tasks: int
    copies_scale: int
    fg_frame_fraction: float
    manifest_fg_fraction: float
    linked_videos: int

    def as_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


def export_copies(manifest: pl.DataFrame, max_episodes: int | None = None) -> tuple[np.ndarray, int]:
    """Copies per manifest row so that copies * length ∝ weight; returns (copies, scale).

    Tries scales k = 1..10 (the lightest row gets k copies) and keeps the first whose FG
    frame fraction is within 0.5 point of the weights' (else the best), never above
    ``max_episodes`` exported episodes (default 20 x the rows) unless k = 1 already is."""
    w = manifest["weight"].to_numpy().astype(np.float64)
    length = manifest["length"].to_numpy().astype(np.float64)
    fg = (manifest["instruction_kind"] == "fg").to_numpy()
    per_frame = w / length
    rel = per_frame / per_frame.min()
    target = float(w[fg].sum() / w.sum())
    cap = max_episodes or 20 * manifest.height
    best: tuple[float, np.ndarray, int] | None = None
    for k in range(1, 11):
        c = np.maximum(np.rint(k * rel), 1).astype(np.int64)
        if k > 1 and c.sum() > cap:
            break
        err = abs(float((c * length)[fg].sum() / (c * length).sum()) - target)
        if best is None or err < best[0] - 1e-12:
            best = (err, c, k)
        if err <= 0.005:
            break
    assert best is not None
    return best[1], best[2]


def _read_tables(paths: list[Path]):
    import pyarrow as pa
    import pyarrow.parquet as pq

    if not paths:
        raise FileNotFoundError("no parquet files")
    return pa.concat_tables([pq.read_table(p) for p in paths])


def _source_tables(src: Path) -> tuple[dict, Any, Any, dict]:
    info_path = src / "meta" / "info.json"
    if not info_path.is_file():
        raise FileNotFoundError(f"{src}: meta/info.json not found (not a LeRobot dataset?)")
    info = json.loads(info_path.read_text())
    if info.get("codebase_version") != "v3.0":
        raise ValueError(f"{src}: codebase_version {info.get('codebase_version')!r}, "
                         "expected v3.0")
    data = _read_tables(sorted((src / "data").glob("*/*.parquet")))
    episodes = _read_tables(sorted((src / "meta" / "episodes").glob("*/*.parquet")))
    stats_path = src / "meta" / "stats.json"
    stats = json.loads(stats_path.read_text()) if stats_path.is_file() else {}
    return info, data, episodes, stats


@dataclass(frozen=True)
class _Plan:
    """The exported episodes in order: source episode index, task text, kind, episode id."""

    source_ep: list[int]
    task: list[str]
    kind: list[str]
    episode_id: list[str]


def _plan(manifest: pl.DataFrame, copies: np.ndarray) -> _Plan:
    """``manifest`` needs ``export_task`` (the task text each row's copies get)."""
    plan = _Plan([], [], [], [])
    for row, c in zip(manifest.iter_rows(named=True), copies.tolist(), strict=True):
        for _ in range(int(c)):
            plan.source_ep.append(int(row["episode_index"]))
            plan.task.append(row["export_task"])
            plan.kind.append(row["instruction_kind"])
            plan.episode_id.append(row["episode_id"])
    return plan


def _frames_by_episode(data) -> dict[int, np.ndarray]:
    eps = data.column("episode_index").to_numpy()
    order = np.argsort(eps, kind="stable")
    bounds = np.flatnonzero(np.diff(eps[order])) + 1
    return {int(eps[g[0]]): g for g in np.split(order, bounds) if len(g)}


def _data_table(data, plan: _Plan, task_index: dict[str, int], raw_task: dict[int, str]):
    """The exported frames: the source rows of each planned episode, re-indexed."""
    import pyarrow as pa

    rows = _frames_by_episode(data)
    missing = sorted({e for e in plan.source_ep if e not in rows})
    if missing:
        raise ValueError(f"source dataset has no frames for episode(s) {missing[:10]}")
    take = np.concatenate([rows[e] for e in plan.source_ep])
    lengths = np.array([len(rows[e]) for e in plan.source_ep])
    table = data.take(pa.array(take))
    new_ep = np.repeat(np.arange(len(plan.source_ep)), lengths)
    cols = {"episode_index": new_ep, "index": np.arange(len(take)),
            "task_index": np.repeat([task_index[t] for t in plan.task], lengths)}
    for name, values in cols.items():
        table = table.set_column(table.schema.get_field_index(name), name,
                                 pa.array(values.astype(np.int64)))
    extra = {"instruction_kind": np.repeat(plan.kind, lengths),
             "source_episode_id": np.repeat(plan.episode_id, lengths),
             "raw_task": np.repeat([raw_task[e] for e in plan.source_ep], lengths)}
    for name, values in extra.items():
        table = table.append_column(name, pa.array(values.tolist(), pa.string()))
    return table.replace_schema_metadata(None), lengths


def _index_stats(values: np.ndarray) -> dict[str, np.ndarray]:
    from lerobot.datasets.compute_stats import get_feature_stats

    return get_feature_stats(values.reshape(-1, 1).astype(np.float64), axis=0, keepdims=False)


def _episode_stats(src_row: dict[str, Any], table, start: int, stop: int
                   ) -> dict[str, dict[str, np.ndarray]]:
    """The source episode's stats, with the re-indexed columns recomputed."""
    out: dict[str, dict[str, np.ndarray]] = {}
    for key, value in src_row.items():
        if key.startswith("stats/") and value is not None:
            feat, stat = key[len("stats/"):].rsplit("/", 1)
            out.setdefault(feat, {})[stat] = np.asarray(value, dtype=np.float64)
    for name in INDEX_COLUMNS:
        out[name] = _index_stats(table.column(name).to_numpy()[start:stop])
    return out


def _episodes_table(episodes, plan: _Plan, lengths: np.ndarray, data):
    """meta/episodes rows: the source row of each planned episode with new indices/task."""
    import pyarrow as pa
    from tqdm import tqdm

    by_ep = {int(r["episode_index"]): r for r in episodes.to_pylist()}
    starts = np.concatenate([[0], np.cumsum(lengths)])
    rows, stats = [], []
    for i, ep in enumerate(tqdm(plan.source_ep, desc="export episodes", unit="ep",
                                disable=len(plan.source_ep) < 200)):
        row = dict(by_ep[ep])
        ep_stats = _episode_stats(row, data, int(starts[i]), int(starts[i + 1]))
        for name in INDEX_COLUMNS:
            for stat, value in ep_stats[name].items():
                key = f"stats/{name}/{stat}"
                if key in row:
                    row[key] = np.asarray(value).tolist()
        row.update({"episode_index": i, "tasks": [plan.task[i]], "length": int(lengths[i]),
                    "data/chunk_index": 0, "data/file_index": 0,
                    "dataset_from_index": int(starts[i]), "dataset_to_index": int(starts[i + 1]),
                    "meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0})
        rows.append(row)
        stats.append(ep_stats)
    return pa.Table.from_pylist(rows, schema=episodes.schema), stats


def _link_videos(src: Path, out: Path, info: dict, episodes) -> int:
    """Hard-link (or symlink) every video file the episodes reference; returns the count."""
    keys = [k for k, f in info["features"].items() if f.get("dtype") == "video"]
    done = set()
    for row in episodes.to_pylist():
        for key in keys:
            rel = info["video_path"].format(video_key=key,
                                            chunk_index=row[f"videos/{key}/chunk_index"],
                                            file_index=row[f"videos/{key}/file_index"])
            if rel in done:
                continue
            source, target = src / rel, out / rel
            if not source.is_file():
                raise FileNotFoundError(f"{source}: video file of episode "
                                        f"{row['episode_index']} ({key}) not found")
            target.parent.mkdir(parents=True, exist_ok=True)
            try:
                os.link(source, target)
            except OSError:
                target.symlink_to(source.resolve())
            done.add(rel)
    return len(done)


def _write_meta(out: Path, info: dict, plan: _Plan, tasks: list[str], frames: int,
                ep_stats: list[dict], meta: dict[str, Any]) -> None:
    import pandas as pd
    from lerobot.datasets.compute_stats import aggregate_stats
    from lerobot.datasets.io_utils import write_stats

    info = {**info, "total_episodes": len(plan.source_ep), "total_frames": frames,
            "total_tasks": len(tasks), "splits": {"train": f"0:{len(plan.source_ep)}"},
            "features": {**info["features"], **{k: dict(_STRING) for k in STRING_FEATURES}}}
    (out / "meta").mkdir(parents=True, exist_ok=True)
    (out / "meta" / "info.json").write_text(json.dumps(info, indent=4))
    pd.DataFrame({"task_index": np.arange(len(tasks), dtype=np.int64)},
                 index=pd.Index(tasks, name="task")).to_parquet(out / "meta" / "tasks.parquet")
    write_stats(aggregate_stats(ep_stats), out)
    (out / "meta" / "finevla_mixture.json").write_text(json.dumps(meta, indent=2,
                                                                  sort_keys=True))


def write_lerobot(src: Path, manifest: pl.DataFrame, out: Path,
                  meta: dict[str, Any] | None = None) -> ExportSummary:
    """Write the export of ``manifest`` (one source; needs ``export_task``) into ``out``."""
    import pyarrow.parquet as pq

    if manifest.height == 0:
        raise ValueError("export: the manifest has no rows")
    info, data, episodes, _stats = _source_tables(src)
    clash = [k for k in STRING_FEATURES if k in info["features"]]
    if clash:
        raise ValueError(f"{src}: already has feature(s) {clash}")
    copies, scale = export_copies(manifest)
    plan = _plan(manifest, copies)
    tasks = list(dict.fromkeys(plan.task))
    raw_task = {int(r["episode_index"]): r["tasks"][0] if r["tasks"] else ""
                for r in episodes.select(["episode_index", "tasks"]).to_pylist()}
    table, lengths = _data_table(data, plan, {t: i for i, t in enumerate(tasks)}, raw_task)
    ep_table, ep_stats = _episodes_table(episodes, plan, lengths, table)
    for rel, t in (("data/chunk-000/file-000.parquet", table),
                   ("meta/episodes/chunk-000/file-000.parquet", ep_table)):
        (out / rel).parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(t, out / rel)
    linked = _link_videos(src, out, info, ep_table)
    fg_frames = float(lengths[np.array(plan.kind) == "fg"].sum()) / float(lengths.sum())
    w = manifest["weight"].to_numpy()
    summary = ExportSummary(len(plan.source_ep), int(lengths.sum()), len(tasks), scale,
                            round(fg_frames, 6),
                            round(float(w[(manifest["instruction_kind"] == "fg").to_numpy()]
                                        .sum() / w.sum()), 6), linked)
    _write_meta(out, info, plan, tasks, int(lengths.sum()), ep_stats,
                {**(meta or {}), **summary.as_dict()})
    return summary


def write_lerobot_atomic(src: Path, manifest: pl.DataFrame, out: Path,
                         meta: dict[str, Any] | None = None) -> ExportSummary:
    """:func:`write_lerobot` into a temporary sibling of ``out``, swapped in on success."""
    with atomic_dir(out) as tmp:
        return write_lerobot(src, manifest, tmp, meta)


INSTRUCTION_ALIASES = {"raw": "raw_only", "fg": "fg_only", "both": "fg_only"}


def _source_dataset(data_root: Path, source: str) -> Path:
    from finevla_pipeline.mixtures.pool import require
    from finevla_pipeline.storage import DataRoot

    root = DataRoot(Path(data_root))
    index = pl.read_parquet(require(root.raw_index(source), source, "raw_episodes"),
                            columns=["dataset_dir"])
    dirs = sorted(set(index["dataset_dir"].drop_nulls().to_list()))
    if len(dirs) > 1:
        raise ValueError(f"{root.raw_index(source)}: episodes of source {source!r} come from "
                         f"several datasets {dirs}; export one at a time")
    return Path(dirs[0]) if dirs else root.raw_dataset_dir(source)


def export_mixture(data_root: str | os.PathLike[str], ratio: str, out: Path,
                   source: str | None = None, fg_text_mode: str = "fg",
                   repo_id: str | None = None) -> ExportSummary:
    """Export the materialized mixture ``ratio`` of one source to ``out`` (replaced
    atomically). ``fg_text_mode="both"`` gives FG rows the task ``"<raw>: <FG>"``."""
    from finevla_pipeline.mixtures.build import load_manifest, mixture_dir
    from finevla_pipeline.mixtures.text import task_text

    if fg_text_mode not in ("fg", "both"):
        raise ValueError(f"fg_text_mode must be 'fg' or 'both', got {fg_text_mode!r}")
    manifest = load_manifest(data_root, ratio)
    sources = sorted(manifest["source"].unique().to_list())
    if source is None and len(sources) > 1:
        raise ValueError(f"mixture {ratio} spans sources {sources}; a LeRobot dataset has "
                         "one feature layout: pick one with --source")
    source = source or sources[0]
    if source not in sources:
        raise ValueError(f"mixture {ratio} has no rows of source {source!r}; it has {sources}")
    manifest = manifest.filter(pl.col("source") == source)
    manifest = manifest.with_columns(pl.col("weight") / pl.col("weight").sum())
    pool = pl.read_parquet(mixture_dir(data_root, ratio) / "episodes.parquet",
                           columns=["episode_id", "raw_instruction"])
    raw = dict(pool.iter_rows())
    manifest = manifest.with_columns(export_task=pl.Series([
        task_text(raw.get(e, ""), text, "both") if kind == "fg" and fg_text_mode == "both"
        else text for e, kind, text in manifest.select(
            "episode_id", "instruction_kind", "instruction").iter_rows()], dtype=pl.String))
    meta = {"ratio": ratio, "source": source, "fg_text_mode": fg_text_mode,
            "repo_id": repo_id or f"finevla/{source}_mix_{ratio.replace(':', '-')}"}
    return write_lerobot_atomic(_source_dataset(Path(data_root), source), manifest, Path(out),
                                meta)
