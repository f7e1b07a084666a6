"""LeRobot sources: v3.0 datasets are read in place; v2.1 datasets are converted.

A v2.1 dataset is hard-linked (or copied) into the data root and converted there with
LeRobot 0.6.1's own converter (``lerobot.scripts.convert_dataset_v21_to_v30``, called in this
process); the source directory is never modified. The conversion is cached: a marker file in the converted dataset records
the source's content hash, and an unchanged source is not converted again.

Reading goes through LeRobot's :class:`LeRobotDatasetMetadata` for the episode table
(tasks, lengths, data/video file locations) and through pyarrow for the frame data: each
episode's rows come from its v3.0 data file, filtered on ``episode_index``.

Every failure names the file: :class:`SourceError` for an unusable source (missing or
corrupt metadata, non-contiguous episode indices, empty dataset, a corrupt data file in a
v2.1 source), :class:`DataFileError` for an unreadable v3.0 data file while reading.
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Iterator
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np
import polars as pl
import pyarrow as pa
import pyarrow.parquet as pq

from finevla_pipeline.storage import atomic_dir, content_hash, episode_id, file_hash

MARKER = ".finevla_source.json"
INDEX_COLUMNS = ("episode_id", "episode_index", "task", "raw_instruction", "length", "fps",
                 "cameras", "video_status", "dataset_dir")
NON_VECTOR_DTYPES = {"video", "image", "string", "language"}


class SourceError(RuntimeError):
    """A source dataset cannot be used; the message names the file."""


class DataFileError(SourceError):
    """A v3.0 data parquet file cannot be read; the message names the file."""


# -- version, hashing, validation ------------------------------------------------------


def read_info(dataset_dir: Path) -> dict:
    path = Path(dataset_dir) / "meta" / "info.json"
    if not path.is_file():
        raise SourceError(f"{path}: not found; is {dataset_dir} a LeRobot dataset?")
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise SourceError(f"{path}: not valid JSON: {err}") from None


def codebase_version(dataset_dir: Path) -> str:
    return str(read_info(dataset_dir).get("codebase_version", "unknown"))


def source_hash(dataset_dir: Path) -> str:
    """Content hash of every file in the dataset (relative path + sha256)."""
    root = Path(dataset_dir)
    parts = []
    for p in sorted(root.rglob("*")):
        if p.is_file() and not p.name.startswith("."):
            parts.append([p.relative_to(root).as_posix(), file_hash(p)])
    return content_hash(parts)


def _read_jsonl(path: Path) -> list[dict]:
    if not path.is_file():
        raise SourceError(f"{path}: not found")
    rows = []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        if line.strip():
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError as err:
                raise SourceError(f"{path}:{n}: not valid JSON: {err}") from None
    return rows


def check_contiguous(indices: list[int], where: Path) -> None:
    """Episodes must be numbered 0..N-1 (LeRobot's converter and reader assume it)."""
    idx = sorted(int(i) for i in indices)
    if idx != list(range(len(idx))):
        missing = sorted(set(range(len(idx))) - set(idx))[:10]
        dup = sorted({i for i in idx if idx.count(i) > 1})[:10]
        raise SourceError(f"{where}: episode indices must be contiguous 0..{len(idx) - 1}; "
                          f"got {len(idx)} episodes, missing {missing}, repeated {dup}, "
                          f"max {idx[-1] if idx else None}. Renumber the episodes (e.g. with "
                          "lerobot-edit-dataset) and re-run.")


def validate_v21(dataset_dir: Path, videos: bool = True) -> dict:
    """Check a v2.1 dataset before conversion (``videos=False``: not its videos); returns
    its info.json."""
    info = read_info(dataset_dir)
    meta = dataset_dir / "meta"
    episodes = _read_jsonl(meta / "episodes.jsonl")
    if not episodes:
        raise SourceError(f"{meta / 'episodes.jsonl'}: empty dataset (no episodes)")
    for n, e in enumerate(episodes, 1):
        if not isinstance(e, dict) or "episode_index" not in e:
            raise SourceError(f"{meta / 'episodes.jsonl'}: line {n}: no 'episode_index' field")
    check_contiguous([e["episode_index"] for e in episodes], meta / "episodes.jsonl")
    chunks = int(info.get("chunks_size", 1000))
    for field in ("features", "data_path"):
        if field not in info:
            raise SourceError(f"{meta / 'info.json'}: no '{field}' field (not a LeRobot v2.1 "
                              "dataset?)")
    video_keys = [k for k, f in info["features"].items() if f.get("dtype") == "video"
                  and videos]
    for e in episodes:
        ep = int(e["episode_index"])
        data = dataset_dir / info["data_path"].format(episode_chunk=ep // chunks, episode_index=ep)
        try:
            n = pq.read_metadata(data).num_rows
        except FileNotFoundError:
            raise SourceError(f"{data}: data file of episode {ep} not found") from None
        except (pa.ArrowException, OSError) as err:
            raise SourceError(f"{data}: corrupt parquet file (episode {ep}): {err}") from None
        if n != int(e["length"]):
            raise SourceError(f"{data}: {n} rows, but {meta / 'episodes.jsonl'} says "
                              f"length {e['length']} for episode {ep}")
        for key in video_keys:
            vid = dataset_dir / info["video_path"].format(
                episode_chunk=ep // chunks, video_key=key, episode_index=ep)
            if not vid.is_file():
                raise SourceError(f"{vid}: video of episode {ep} not found (a v2.1 dataset "
                                  "needs every video to be converted)")
            check_video_decodes(vid, ep)
    data_files = sorted((dataset_dir / "data").glob("*/*.parquet"))
    if len(data_files) != len(episodes):
        raise SourceError(f"{dataset_dir / 'data'}: {len(data_files)} parquet files but "
                          f"{len(episodes)} episodes in {meta / 'episodes.jsonl'}")
    return info


def check_video_decodes(path: Path, episode: int) -> None:
    """Open ``path`` and decode its first frame (PyAV); a garbage file fails here, naming
    itself, instead of deep inside the converter working on a temporary copy."""
    import av

    try:
        with av.open(str(path)) as container:
            if not container.streams.video:
                raise SourceError(f"{path}: video of episode {episode} has no video stream")
            next(container.decode(video=0))
    except SourceError:
        raise
    except StopIteration:
        raise SourceError(f"{path}: video of episode {episode} has no frames") from None
    except Exception as err:  # noqa: BLE001 -- PyAV/FFmpeg raise many kinds; named here
        raise SourceError(f"{path}: video of episode {episode} cannot be decoded: "
                          f"{str(err).splitlines()[0] if str(err) else type(err).__name__}"
                          ) from None


# -- episode stats for v2.1 datasets that lack them -----------------------------------------


def _jsonable_stats(stats: dict) -> dict:
    return {k: {s: np.asarray(v).tolist() for s, v in st.items()} for k, st in stats.items()}


def _video_stats(path: Path, length: int, fps: float) -> dict:
    from lerobot.datasets.compute_stats import get_feature_stats
    from lerobot.datasets.video_utils import decode_video_frames

    n = min(length, 10)
    ts = [float(t) for t in np.linspace(0, (length - 1) / fps, n)]
    frames = decode_video_frames(path, ts, tolerance_s=0.5 / fps, return_uint8=True).numpy()
    st = get_feature_stats(frames.astype(np.float64), axis=(0, 2, 3), keepdims=True)
    return {k: v if k == "count" else np.squeeze(v / 255.0, axis=0) for k, v in st.items()}


def compute_episodes_stats(dataset_dir: Path, info: dict) -> list[dict]:
    """Per-episode stats in v2.1's ``episodes_stats.jsonl`` form, computed with LeRobot's
    ``compute_episode_stats`` (numeric features) and sampled frames (video features)."""
    from lerobot.datasets.compute_stats import compute_episode_stats

    feats = info["features"]
    chunks = int(info.get("chunks_size", 1000))
    out = []
    for e in _read_jsonl(dataset_dir / "meta" / "episodes.jsonl"):
        ep = int(e["episode_index"])
        data = dataset_dir / info["data_path"].format(episode_chunk=ep // chunks, episode_index=ep)
        table = pq.read_table(data)
        numeric = {k: f for k, f in feats.items() if f["dtype"] not in NON_VECTOR_DTYPES
                   and k in table.column_names}
        ep_data = {k: _column_array(table, k) for k in numeric}
        stats = compute_episode_stats(ep_data, numeric)
        for key, f in feats.items():
            if f["dtype"] == "video":
                vid = dataset_dir / info["video_path"].format(
                    episode_chunk=ep // chunks, video_key=key, episode_index=ep)
                stats[key] = _video_stats(vid, int(e["length"]), float(info["fps"]))
        out.append({"episode_index": ep, "stats": _jsonable_stats(stats)})
    return out


def _ensure_episodes_stats(work: Path, info: dict) -> bool:
    path = work / "meta" / "episodes_stats.jsonl"
    if path.is_file():
        return False
    rows = compute_episodes_stats(work, info)
    path.write_text("".join(json.dumps(r) + "\n" for r in rows))
    return True


# -- preparation -------------------------------------------------------------------------


@dataclass(frozen=True)
class Prepared:
    dataset_dir: Path
    version: str
    converted: bool  # True when this call ran the converter
    stats_computed: bool = False


def _run_converter(work: Path, repo_id: str) -> None:
    """LeRobot's converter (``convert_dataset_v21_to_v30.convert_dataset``, what its CLI
    calls) in this process: a subprocess would import torch/transformers/datasets a second
    time, which cost as much as the conversion itself (docs/ingest.md, "Ingest speed")."""
    import av.logging
    from lerobot.scripts.convert_dataset_v21_to_v30 import convert_dataset

    level = av.logging.get_level()
    av.logging.set_level(av.logging.ERROR)  # no FFmpeg "moving the moov atom" per episode
    try:
        convert_dataset(repo_id=repo_id, root=work, push_to_hub=False)
    except Exception as err:
        raise SourceError(f"{work}: LeRobot's v2.1 -> v3.0 converter failed: "
                          f"{type(err).__name__}: {err}") from err
    finally:
        av.logging.set_level(level)


def _link_or_copy(src: str, dst: str) -> None:
    """Hard-link a source file into the work copy (the converter only reads the v2.1
    files, then moves the folder aside), copying where links are not possible."""
    try:
        os.link(src, dst)
    except OSError:
        shutil.copy2(src, dst)


def _marker(path: Path) -> dict:
    try:
        return json.loads((path / MARKER).read_text())
    except (OSError, json.JSONDecodeError):
        return {}


def _replace_file(path: Path, text: str) -> None:
    """Write ``path`` as a new file: the work copy's files are hard links to the source's."""
    path.unlink(missing_ok=True)
    path.write_text(text)


def drop_videos(work: Path, info: dict) -> dict:
    """``video: none``: the work copy's info.json (and episodes_stats.jsonl) without video
    features, so LeRobot's converter writes a v3.0 dataset without cameras."""
    keys = {k for k, f in info["features"].items() if f.get("dtype") == "video"}
    info = {**info, "features": {k: f for k, f in info["features"].items() if k not in keys},
            "video_path": None, "total_videos": 0}
    _replace_file(work / "meta" / "info.json", json.dumps(info, indent=4))
    stats = work / "meta" / "episodes_stats.jsonl"
    if stats.is_file():
        rows = _read_jsonl(stats)
        for r in rows:
            r["stats"] = {k: v for k, v in (r.get("stats") or {}).items() if k not in keys}
        _replace_file(stats, "".join(json.dumps(r) + "\n" for r in rows))
    return info


def convert_v21(src_dir: Path, out_dir: Path, repo_id: str, video: str = "check") -> Prepared:
    """Copy ``src_dir`` (v2.1) to ``out_dir`` and convert it there; cached by content hash.

    ``video="none"``: the videos are neither checked nor converted (nor needed)."""
    from lerobot import __version__ as lerobot_version

    h = source_hash(src_dir)
    mark = _marker(out_dir)
    if mark.get("source_hash") == h and mark.get("lerobot") == lerobot_version \
            and mark.get("video", "check") == video and (out_dir / "meta" / "info.json").is_file():
        return Prepared(out_dir, "v2.1", converted=False)
    info = validate_v21(src_dir, videos=video != "none")
    with atomic_dir(out_dir) as tmp:
        work = tmp / "work"
        shutil.copytree(src_dir, work / "dataset", copy_function=_link_or_copy)
        if video == "none":
            info = drop_videos(work / "dataset", info)
        stats_computed = _ensure_episodes_stats(work / "dataset", info)
        _run_converter(work / "dataset", repo_id)
        for entry in (work / "dataset").iterdir():
            os.replace(entry, tmp / entry.name)
        shutil.rmtree(work)
        (tmp / MARKER).write_text(json.dumps({
            "source": str(src_dir), "source_hash": h, "lerobot": lerobot_version,
            "from_version": "v2.1", "stats_computed": stats_computed, "video": video},
            indent=2) + "\n")
    return Prepared(out_dir, "v2.1", converted=True, stats_computed=stats_computed)


def prepare_lerobot(src_dir: str | Path, out_dir: str | Path, repo_id: str,
                    video: str = "check") -> Prepared:
    """The v3.0 dataset for a LeRobot source: ``src_dir`` itself (v3.0) or a converted copy
    at ``out_dir`` (v2.1; ``video="none"``: converted without its videos)."""
    src = Path(src_dir)
    if not src.is_dir():
        raise SourceError(f"{src}: source dataset directory not found")
    version = codebase_version(src)
    if version == "v3.0":
        open_dataset(src).episodes_table  # validate now: fail naming the file  # noqa: B018
        return Prepared(src, version, converted=False)
    if version == "v2.1":
        return convert_v21(src, Path(out_dir), repo_id, video)
    raise SourceError(f"{src / 'meta' / 'info.json'}: codebase_version {version!r} is not "
                      "supported (expected 'v2.1' or 'v3.0')")


# -- reading v3.0 ------------------------------------------------------------------------


class RaggedColumnError(ValueError):
    """A vector column whose rows do not all have the same number of values."""


def _ragged(col: pa.Array, key: str) -> None:
    """Raise RaggedColumnError when a variable-length list column's rows differ in size."""
    lengths = col.value_lengths()
    if lengths.null_count:
        row = int(np.flatnonzero(lengths.is_null().to_numpy(zero_copy_only=False))[0])
        raise RaggedColumnError(f"column {key!r}: row {row} is null (expected a vector)")
    n = lengths.to_numpy(zero_copy_only=False)
    if len(n) and n.min() != n.max():
        row = int(np.flatnonzero(n != n[0])[0])
        raise RaggedColumnError(f"column {key!r} has ragged rows: row 0 has {int(n[0])} "
                                f"values, row {row} has {int(n[row])}")


def _column_array(table: pa.Table, key: str) -> np.ndarray:
    col = table.column(key).combine_chunks()
    if pa.types.is_list(col.type) or pa.types.is_large_list(col.type):
        _ragged(col, key)
    if pa.types.is_fixed_size_list(col.type) or pa.types.is_list(col.type) \
            or pa.types.is_large_list(col.type):
        flat = col.flatten().to_numpy(zero_copy_only=False)
        return flat.reshape(len(col), -1).astype(np.float64)
    return col.to_numpy(zero_copy_only=False)


class LeRobotV3:
    """Read access to one LeRobot v3.0 dataset directory."""

    def __init__(self, dataset_dir: str | Path):
        self.dir = Path(dataset_dir)

    @cached_property
    def meta(self):  # -> LeRobotDatasetMetadata
        from lerobot.datasets.dataset_metadata import LeRobotDatasetMetadata

        info = read_info(self.dir)
        if info.get("codebase_version") != "v3.0":
            raise SourceError(f"{self.dir / 'meta' / 'info.json'}: codebase_version "
                              f"{info.get('codebase_version')!r}, expected 'v3.0'")
        if int(info.get("total_episodes", 0)) == 0:
            raise SourceError(f"{self.dir / 'meta' / 'info.json'}: empty dataset "
                              "(total_episodes is 0)")
        try:
            return LeRobotDatasetMetadata(f"local/{self.dir.name}", root=self.dir)
        except FileNotFoundError as err:
            raise SourceError(f"{self.dir / 'meta'}: incomplete metadata: {err}") from None
        except (pa.ArrowException, OSError, ValueError) as err:
            raise SourceError(f"{self.dir / 'meta' / 'episodes'}: unreadable episode "
                              f"metadata: {err}") from None

    @property
    def fps(self) -> float:
        return float(self.meta.fps)

    @property
    def video_keys(self) -> list[str]:
        return sorted(self.meta.video_keys)

    @cached_property
    def vector_keys(self) -> list[str]:
        return [k for k, f in self.meta.features.items() if f["dtype"] not in NON_VECTOR_DTYPES]

    @cached_property
    def episodes_table(self) -> pl.DataFrame:
        """The meta/episodes table (no stats columns), sorted by episode_index."""
        eps = self.meta.episodes
        if eps is None or len(eps) == 0:
            raise SourceError(f"{self.dir / 'meta' / 'episodes'}: empty dataset (no episodes)")
        df = pl.from_arrow(eps.data.table).sort("episode_index")
        check_contiguous(df["episode_index"].to_list(), self.dir / "meta" / "episodes")
        return df

    def episode(self, episode_index: int) -> dict:
        return self.episodes_table.row(int(episode_index), named=True)

    def data_file(self, episode_index: int) -> Path:
        return self.dir / self.meta.get_data_file_path(int(episode_index))

    def video_file(self, episode_index: int, key: str) -> Path:
        return self.dir / self.meta.get_video_file_path(int(episode_index), key)

    def _read(self, path: Path, filters=None) -> pa.Table:
        cols = self.vector_keys
        try:
            return pq.read_table(path, columns=cols, filters=filters)
        except FileNotFoundError:
            raise DataFileError(f"{path}: data file not found") from None
        except (pa.ArrowException, OSError) as err:
            raise DataFileError(f"{path}: corrupt or unreadable parquet file: {err}") from None

    def _split(self, table: pa.Table) -> dict[str, np.ndarray]:
        return {k: _column_array(table, k) for k in table.column_names}

    def vectors(self, episode_index: int) -> dict[str, np.ndarray]:
        """One episode's numeric columns (``(T, D)`` float64 for vectors, ``(T,)`` scalars),
        sorted by frame_index."""
        path = self.data_file(episode_index)
        table = self._read(path, filters=[("episode_index", "==", int(episode_index))])
        if "frame_index" in table.column_names:
            table = table.sort_by("frame_index")
        try:
            return self._split(table)
        except RaggedColumnError as err:
            raise DataFileError(f"{path}: episode {episode_index}: {err}") from None

    def iter_vectors(self) -> Iterator[tuple[int, dict[str, np.ndarray] | DataFileError]]:
        """``(episode_index, vectors or the DataFileError)`` for every episode, in order;
        each data file is read once (only the file in use is held in memory)."""
        current: Path | None = None
        loaded: tuple[pa.Table, dict[int, np.ndarray]] | DataFileError | None = None
        for ep in self.episodes_table["episode_index"].to_list():
            path = self.data_file(ep)
            if path != current:
                current = path
                try:
                    table = self._read(path)
                    loaded = (table, _group_rows(table))
                except DataFileError as err:
                    loaded = err
            if isinstance(loaded, DataFileError):
                yield ep, loaded
                continue
            assert loaded is not None
            rows = loaded[1].get(ep)
            if rows is None:
                yield ep, DataFileError(f"{path}: no rows for episode {ep}")
                continue
            try:
                vectors: dict[str, np.ndarray] | DataFileError = self._split(loaded[0].take(rows))
            except RaggedColumnError as err:
                vectors = DataFileError(f"{path}: episode {ep}: {err}")
            yield ep, vectors


def _group_rows(table: pa.Table) -> dict[int, np.ndarray]:
    """episode_index -> row indices sorted by frame_index."""
    ep = table.column("episode_index").to_numpy()
    fr = table.column("frame_index").to_numpy() if "frame_index" in table.column_names \
        else np.arange(len(ep))
    order = np.lexsort((fr, ep))
    eps_sorted = ep[order]
    bounds = np.flatnonzero(np.diff(eps_sorted)) + 1
    return {int(g[0]): o for g, o in zip(np.split(eps_sorted, bounds), np.split(order, bounds),
                                         strict=True) if len(g)}


def open_dataset(dataset_dir: str | Path) -> LeRobotV3:
    return LeRobotV3(dataset_dir)


def load_episode_vectors(dataset_dir: str | Path, episode_index: int) -> dict[str, np.ndarray]:
    """The numeric columns of one episode of a v3.0 dataset (pyarrow, filtered read)."""
    return LeRobotV3(dataset_dir).vectors(episode_index)


VIDEO_SKIPPED = "skipped"  # video_status of every episode of a ``video: none`` source


def index_video_status(ds: LeRobotV3, episode_index: int) -> str:
    """``none`` (no cameras), ``ok`` (every video file present) or ``missing``."""
    if not ds.video_keys:
        return "none"
    ok = all(ds.video_file(episode_index, k).is_file() for k in ds.video_keys)
    return "ok" if ok else "missing"


def build_index(dataset_dir: str | Path, source: str, *, video: str = "check"
                ) -> pl.DataFrame:
    """``raw/<source>/index.parquet``: one row per episode, sorted by episode_index.

    ``video="none"`` (the source's ``video: none``): the dataset's videos are ignored,
    ``cameras`` is empty and ``video_status`` is :data:`VIDEO_SKIPPED`."""
    ds = LeRobotV3(dataset_dir)
    eps = ds.episodes_table
    cameras = [] if video == "none" else ds.video_keys
    rows = []
    for e in eps.iter_rows(named=True):
        ep = int(e["episode_index"])
        tasks = [str(t) for t in (e.get("tasks") or [])]
        status = VIDEO_SKIPPED if video == "none" else index_video_status(ds, ep)
        rows.append({
            "episode_id": episode_id(source, ep), "episode_index": ep,
            "task": tasks[0] if tasks else "", "raw_instruction": " ".join(tasks),
            "length": int(e["length"]), "fps": ds.fps, "cameras": cameras,
            "video_status": status, "dataset_dir": str(ds.dir),
        })
    schema = {"episode_id": pl.String, "episode_index": pl.Int64, "task": pl.String,
              "raw_instruction": pl.String, "length": pl.Int64, "fps": pl.Float64,
              "cameras": pl.List(pl.String), "video_status": pl.String,
              "dataset_dir": pl.String}
    return pl.DataFrame(rows, schema=schema)
