"""Write converted episodes (MCAP, HDF5) as a LeRobot v3.0 dataset, atomically and cached.

The dataset is made with LeRobot's own ``LeRobotDataset.create`` / ``add_frame`` /
``save_episode`` / ``finalize`` (h264 video, streaming encoding), so what the DAG reads next is
exactly what LeRobot writes; only the encoder thread is ours
(:mod:`finevla_pipeline.sources.video_encode`: the same stream without LeRobot's per-frame PIL
round trip). :func:`rejected_inputs` gives ``raw_episodes`` the rejected input episodes. Beside it, ``finevla_conversion.parquet`` keeps one row per
input episode: where it came from, whether it was written (and as which episode index) or
rejected, and the reason. A marker file records the hash of the inputs and of the source
settings: an unchanged source is not converted again. Everything is written into a temporary
directory that replaces the old dataset only when complete, so a failed conversion leaves
the previous good one in place.
"""

from __future__ import annotations

import io
import json
import os
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import polars as pl

from finevla_pipeline.storage import atomic_dir, write_parquet

MARKER = ".finevla_source.json"
CONVERSION = "finevla_conversion.parquet"
CONVERTER_VERSION = 1
STATE_KEY = "observation.state"
VIDEO_GOP = 2  # LeRobot's default: a keyframe every 2 frames, for random access in training
ACTION_KEY = "action"
ENCODER_QUEUE = 64  # frames per camera between add_frame and the encoder (back-pressure)


class ConversionError(RuntimeError):
    """A source cannot be converted; the message names the file, topic or key."""


@dataclass
class Episode:
    """One converted episode: ``(T, D)`` state and action on the fps grid, ``T`` images per
    camera (``(H, W, 3)`` uint8 arrays, or encoded JPEG/PNG bytes decoded while writing)."""

    origin: str  # e.g. "bags/ep_03.mcap" or "demo.hdf5:data/demo_2"
    task: str
    state: np.ndarray
    action: np.ndarray
    images: dict[str, Sequence[np.ndarray | bytes]] = field(default_factory=dict)
    start_s: float = 0.0  # the first grid time, in the source's clock
    state_names: list[str] | None = None
    action_names: list[str] | None = None


@dataclass(frozen=True)
class Rejected:
    """An input episode that is not written, with its reason (``code: detail``)."""

    origin: str
    reason: str


@dataclass(frozen=True)
class Layout:
    """The dataset's fixed shape: every episode must match it."""

    fps: int
    state_dim: int
    action_dim: int
    cameras: dict[str, tuple[int, int]]  # name -> (height, width)
    robot_type: str = "unknown"
    state_names: list[str] | None = None
    action_names: list[str] | None = None


def decode_image(img: np.ndarray | bytes) -> np.ndarray:
    """An ``(H, W, 3)`` uint8 image from an array or JPEG/PNG bytes (JPEG through
    torchvision's libjpeg-turbo decoder, about 2x PIL's speed; anything else through PIL)."""
    if isinstance(img, np.ndarray):
        return img
    if img[:2] == b"\xff\xd8":
        import torch
        from torchvision.io import ImageReadMode, decode_jpeg

        try:
            t = decode_jpeg(torch.frombuffer(bytearray(img), dtype=torch.uint8),
                            mode=ImageReadMode.RGB)
            return t.permute(1, 2, 0).numpy()
        except RuntimeError:
            pass  # a JPEG torchvision refuses: PIL below
    from PIL import Image

    with Image.open(io.BytesIO(img)) as im:
        return np.asarray(im.convert("RGB"))


def _prefetched(items: Sequence, fn: Callable, pool, ahead: int = 8):
    """``fn(x)`` for each item, computed ``ahead`` items early on ``pool`` (decoding runs
    while LeRobot's encoder thread and ``add_frame`` work)."""
    from collections import deque

    futures: deque = deque()
    it = iter(items)
    for x in it:
        futures.append(pool.submit(fn, x))
        if len(futures) >= ahead:
            break
    for x in it:
        yield futures.popleft().result()
        futures.append(pool.submit(fn, x))
    while futures:
        yield futures.popleft().result()


def _bounded_feed(enc):
    """LeRobot's encoder (the benchmark's peer) drops a frame when its queue is full, and a
    queue that is never full holds every decoded frame: wait while it holds ENCODER_QUEUE."""
    import time

    feed = enc.feed_frame

    def bounded(key, image):
        while enc._frame_queues[key].qsize() > ENCODER_QUEUE:
            time.sleep(0.002)
        feed(key, image)
    return bounded


def image_size(img: np.ndarray | bytes) -> tuple[int, int]:
    """(height, width) without decoding the pixels of encoded bytes."""
    if isinstance(img, np.ndarray):
        return int(img.shape[0]), int(img.shape[1])
    from PIL import Image

    with Image.open(io.BytesIO(img)) as im:
        return int(im.size[1]), int(im.size[0])


def features(layout: Layout) -> dict:
    feats: dict = {
        STATE_KEY: {"dtype": "float32", "shape": (layout.state_dim,),
                    "names": layout.state_names},
        ACTION_KEY: {"dtype": "float32", "shape": (layout.action_dim,),
                     "names": layout.action_names},
    }
    for cam, (h, w) in layout.cameras.items():
        feats[f"observation.images.{cam}"] = {"dtype": "video", "shape": (h, w, 3),
                                              "names": ["height", "width", "channel"]}
    return feats


def read_marker(out_dir: Path) -> dict:
    try:
        return json.loads((Path(out_dir) / MARKER).read_text())
    except (OSError, json.JSONDecodeError):
        return {}


def is_current(out_dir: Path, digest: str) -> bool:
    """True when ``out_dir`` holds a complete conversion of inputs hashing to ``digest``."""
    mark = read_marker(out_dir)
    return mark.get("hash") == digest and mark.get("converter") == CONVERTER_VERSION \
        and (Path(out_dir) / "meta" / "info.json").is_file()


def _quiet() -> None:
    import logging

    import datasets

    datasets.disable_progress_bars()
    try:
        import av

        av.logging.set_level(av.logging.ERROR)
    except (ImportError, AttributeError):
        pass
    logging.getLogger("lerobot").setLevel(logging.WARNING)


def _add_episode(ds, ep: Episode, layout: Layout, pool) -> None:
    keys = {cam: f"observation.images.{cam}" for cam in layout.cameras}
    state = ep.state.astype(np.float32)
    action = ep.action.astype(np.float32)
    frames = {cam: _prefetched(ep.images[cam], decode_image, pool) for cam in keys}
    for t in range(len(state)):
        frame = {STATE_KEY: state[t], ACTION_KEY: action[t], "task": ep.task}
        for cam, key in keys.items():
            frame[key] = next(frames[cam])
        ds.add_frame(frame)
    ds.save_episode(parallel_encoding=False)


def _conversion_row(origin: str, index: int | None, reason: str | None, n: int,
                    start_s: float) -> dict:
    return {"origin": origin, "episode_index": index, "kept": reason is None,
            "reason": reason, "reason_code": None if reason is None else reason.split(":", 1)[0],
            "frames": n, "start_s": start_s}


def write_dataset(out_dir: str | os.PathLike[str], items: Iterable[Episode | Rejected],
                  layout_of: Callable[[Episode], Layout], repo_id: str, digest: str,
                  where: str, *, lerobot_encoder: bool = False) -> Path:
    """Write every :class:`Episode` of ``items`` (rejections are only recorded) as one LeRobot
    v3.0 dataset at ``out_dir``; ``layout_of`` fixes the layout from the first episode.
    An episode whose shapes differ from the first is rejected (``shape_mismatch``).

    Videos go through :class:`~finevla_pipeline.sources.video_encode.FrameEncoder` (LeRobot's
    streaming encoder without its PIL round trip, same stream); ``lerobot_encoder=True`` uses
    LeRobot's own (the benchmark's peer)."""
    from concurrent.futures import ThreadPoolExecutor

    _quiet()
    out = Path(out_dir)
    rows: list[dict] = []
    with atomic_dir(out) as tmp, ThreadPoolExecutor(1, thread_name_prefix="decode") as pool:
        ds, layout = None, None
        for item in items:
            if isinstance(item, Rejected):
                rows.append(_conversion_row(item.origin, None, item.reason, 0, 0.0))
                continue
            if ds is None:
                layout = layout_of(item)
                ds = _create(repo_id, layout, tmp / "ds", lerobot_encoder)
            assert layout is not None
            bad = _mismatch(item, layout)
            if bad:
                rows.append(_conversion_row(item.origin, None, f"shape_mismatch: {bad}",
                                            len(item.state), item.start_s))
                continue
            _add_episode(ds, item, layout, pool)
            rows.append(_conversion_row(item.origin, ds.meta.total_episodes - 1, None,
                                        len(item.state), item.start_s))
        _finish(ds, rows, tmp, where)
        (tmp / MARKER).write_text(json.dumps({"hash": digest, "converter": CONVERTER_VERSION,
                                              "source": where}, indent=2) + "\n")
    return out


def _create(repo_id: str, layout: Layout, root: Path, lerobot_encoder: bool):
    """An empty LeRobot dataset of ``layout`` at ``root``: h264, streaming encoding."""
    from lerobot.configs.video import RGBEncoderConfig
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from finevla_pipeline.sources.video_encode import ConvertedDataset

    cls = LeRobotDataset if lerobot_encoder else ConvertedDataset
    ds = cls.create(
        repo_id, fps=layout.fps, features=features(layout), root=root,
        robot_type=layout.robot_type, use_videos=bool(layout.cameras),
        rgb_encoder=RGBEncoderConfig(vcodec="h264", preset="ultrafast", g=VIDEO_GOP)
        if layout.cameras else None,
        streaming_encoding=bool(layout.cameras),
        encoder_queue_maxsize=100_000 if lerobot_encoder else ENCODER_QUEUE)
    if lerobot_encoder and layout.cameras:
        ds.writer._streaming_encoder.feed_frame = _bounded_feed(ds.writer._streaming_encoder)
    return ds


def _mismatch(ep: Episode, layout: Layout) -> str | None:
    if ep.state.shape[1] != layout.state_dim or ep.action.shape[1] != layout.action_dim:
        return (f"{ep.origin}: state/action widths {ep.state.shape[1]}/{ep.action.shape[1]}, "
                f"the dataset's are {layout.state_dim}/{layout.action_dim}")
    for cam, size in layout.cameras.items():
        got = image_size(ep.images[cam][0])
        if got != size:
            return f"{ep.origin}: camera {cam} is {got[1]}x{got[0]}, the dataset's {size[1]}x{size[0]}"
    return None


def _finish(ds, rows: list[dict], tmp: Path, where: str) -> None:
    if ds is None:
        reasons = "; ".join(f"{r['origin']}: {r['reason']}" for r in rows[:10])
        raise ConversionError(f"{where}: no episode could be converted "
                              f"({len(rows)} rejected): {reasons or 'no input episodes'}")
    ds.finalize()
    from finevla_policy.sim.dataset import check_video_segments

    try:
        check_video_segments(tmp / "ds")  # every episode's video holds all its frames
    except RuntimeError as err:
        raise ConversionError(f"{where}: {err}") from None
    for entry in (tmp / "ds").iterdir():
        os.replace(entry, tmp / entry.name)
    (tmp / "ds").rmdir()
    schema = {"origin": pl.String, "episode_index": pl.Int64, "kept": pl.Boolean,
              "reason": pl.String, "reason_code": pl.String, "frames": pl.Int64,
              "start_s": pl.Float64}
    write_parquet(pl.DataFrame(rows, schema=schema), tmp / CONVERSION)


def read_conversion(dataset_dir: str | os.PathLike[str]) -> pl.DataFrame:
    """The per-input-episode table written beside a converted dataset."""
    return pl.read_parquet(Path(dataset_dir) / CONVERSION)


REJECTED_SCHEMA = {"episode_id": pl.String, "origin": pl.String, "stage": pl.String,
                   "kept": pl.Boolean, "reason": pl.String, "reason_code": pl.String,
                   "frames": pl.Int64, "start_s": pl.Float64}


def rejected_inputs(dataset_dir: str | os.PathLike[str] | None, source: str) -> pl.DataFrame:
    """One row per input episode the converter rejected (``raw/<source>/rejected.parquet``):
    ``episode_id`` ``<source>/input:<origin>`` (it has no episode index), ``stage``
    ``raw_episodes``, ``kept`` false, the reason and its code. Empty for a dataset without a
    conversion table (``None``: a source that is not converted)."""
    path = None if dataset_dir is None else Path(dataset_dir) / CONVERSION
    if path is None or not path.is_file():
        return pl.DataFrame(schema=REJECTED_SCHEMA)
    try:
        conv = pl.read_parquet(path).filter(~pl.col("kept"))
    except (OSError, pl.exceptions.PolarsError) as err:
        raise ConversionError(f"{path}: unreadable conversion table: {err}") from None
    return conv.select(
        (pl.lit(f"{source}/input:") + pl.col("origin")).alias("episode_id"), "origin",
        pl.lit("raw_episodes").alias("stage"), "kept", "reason", "reason_code", "frames",
        "start_s").cast(REJECTED_SCHEMA)


def zoh_next_state(state: np.ndarray) -> np.ndarray:
    """Derived action when a source records none: ``action[t] = state[t+1]`` (last repeats)."""
    return np.concatenate([state[1:], state[-1:]], axis=0) if len(state) else state
