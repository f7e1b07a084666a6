"""``format: mcap``: ROS 2 bags (MCAP storage) -> a LeRobot v3.0 dataset.

The source's ``mcap:`` block is a topic map (see :class:`finevla_pipeline.config.McapSpec`):
``state`` and ``action`` streams concatenate, in order, into ``observation.state`` and
``action``; ``cameras`` name image topics (``sensor_msgs/Image`` or ``CompressedImage``).

Episodes: one bag (``.mcap`` file or rosbag2 directory) per episode (``split: bag``), or a
bag cut at each message of ``marker_topic`` (``split: marker``) or wherever every mapped
topic is silent for ``gap_s`` (``split: gap``).

Resampling onto ``t0 + k / fps``: ``t0`` is the latest first stamp of the mapped topics, the
grid runs to the last stamp of any of them. State and action streams are zero-order held
(the latest message at or before each grid time); cameras take the nearest image within
``image_tolerance_s``. An episode is rejected, with a reason, when a topic is missing, its
stamps go backwards, it has a gap longer than ``state_tolerance_s``, it stops more than that
before the episode ends, no image lies within the tolerance of a grid time, or its images
change size; nothing is filled in silently.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from finevla_pipeline.config import McapSpec, StreamSpec
from finevla_pipeline.sources.mcap_read import (
    McapSourceError,
    TruncatedBag,
    bag_files,
    bag_metadata_value,
    channels_and_metadata,
    iter_decoded,
    list_bags,
    ros_type,
)
from finevla_pipeline.sources.writer import Episode, Layout, Rejected, write_dataset, zoh_next_state
from finevla_pipeline.storage import content_hash, file_hash

POSE_TYPES = ("geometry_msgs/PoseStamped", "geometry_msgs/Pose", "geometry_msgs/TransformStamped")
ARRAY_TYPES = ("std_msgs/Float64MultiArray", "std_msgs/Float32MultiArray")
SCALAR_TYPES = ("std_msgs/Float64", "std_msgs/Float32")
IMAGE_TYPES = ("sensor_msgs/Image", "sensor_msgs/CompressedImage")
POSE_NAMES = ("x", "y", "z", "qx", "qy", "qz", "qw")


class _Reject(Exception):
    """Internal: the current episode (or bag) is rejected with this reason."""


@dataclass
class Series:
    """One mapped stream of one bag: stamps (ns, in the order read) and values."""

    stamps: list[int] = field(default_factory=list)
    values: list[Any] = field(default_factory=list)
    names: list[str] | None = None
    pose: bool = False  # values are [x y z qx qy qz qw]

    log_times: list[int] = field(default_factory=list)

    def by_log_time(self) -> None:
        """Put the messages in recording order (stable), whatever order the file holds them
        in; the stamps' own order is then checked per episode."""
        order = np.argsort(np.asarray(self.log_times, np.int64), kind="stable")
        if np.any(np.diff(order) != 1):
            self.stamps = [self.stamps[i] for i in order]
            self.values = [self.values[i] for i in order]
            self.log_times = [self.log_times[i] for i in order]

    def arrays(self) -> tuple[np.ndarray, list[Any]]:
        return np.asarray(self.stamps, dtype=np.int64), self.values


# -- message -> values ----------------------------------------------------------------------


def _stamp(msg: Any, log_time: int, mode: str) -> int:
    header = getattr(msg, "header", None)
    if mode == "header" and header is not None:
        ns = int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)
        if ns > 0:
            return ns
    return int(log_time)


def _pose7(p: Any, translation: bool = False) -> np.ndarray:
    pos = p.translation if translation else p.position
    rot = p.rotation if translation else p.orientation
    return np.array([pos.x, pos.y, pos.z, rot.x, rot.y, rot.z, rot.w], dtype=np.float64)


def _joint_values(st: StreamSpec, msg: Any, series: Series) -> np.ndarray:
    names = list(msg.name)
    arr = list(getattr(msg, st.field))
    if series.names is None:
        series.names = list(st.names) if st.names else names
    index = {n: i for i, n in enumerate(names)}
    missing = [n for n in series.names if n not in index]
    if missing or len(arr) < len(names):
        raise _Reject(f"joint_missing: {st.topic}: message lacks {st.field} of joints "
                      f"{missing or names[len(arr):]} (has {names})")
    return np.array([arr[index[n]] for n in series.names], dtype=np.float64)


def _tf_value(st: StreamSpec, msg: Any) -> tuple[np.ndarray, Any] | None:
    for tr in msg.transforms:
        if tr.header.frame_id.lstrip("/") == (st.parent or "").lstrip("/") and \
                tr.child_frame_id.lstrip("/") == (st.frame or "").lstrip("/"):
            return _pose7(tr.transform, translation=True), tr
    return None


def vector_of(st: StreamSpec, type_: str, msg: Any, series: Series) -> tuple[np.ndarray, Any] | None:
    """The values one message contributes to a state/action stream (None: not for it), and
    the object whose header stamps it."""
    if type_ == "sensor_msgs/JointState":
        return _joint_values(st, msg, series), msg
    if type_ == "tf2_msgs/TFMessage" or type_ in POSE_TYPES:
        series.pose = True
    if type_ == "tf2_msgs/TFMessage":
        return _tf_value(st, msg)
    if type_ in POSE_TYPES:
        inner = msg.pose if type_ == "geometry_msgs/PoseStamped" else msg
        if type_ == "geometry_msgs/TransformStamped":
            return _pose7(msg.transform, translation=True), msg
        return _pose7(inner), msg
    if type_ in ARRAY_TYPES:
        v = np.asarray(msg.data, dtype=np.float64)
        if st.width is not None and v.size != st.width:
            raise _Reject(f"width_mismatch: {st.topic}: a message has {v.size} values, "
                          f"width is {st.width}")
        return v, msg
    if type_ in SCALAR_TYPES:
        return np.array([float(msg.data)]), msg
    raise McapSourceError(f"topic {st.topic}: message type {type_} cannot feed a state or "
                          f"action stream (supported: JointState, {', '.join(POSE_TYPES)}, "
                          f"TFMessage, Float32/64(MultiArray))")


def image_of(type_: str, msg: Any, topic: str) -> np.ndarray | bytes:
    if type_ == "sensor_msgs/CompressedImage":
        return bytes(msg.data)
    if type_ != "sensor_msgs/Image":
        raise McapSourceError(f"camera topic {topic}: type {type_} is not an image type "
                              f"({', '.join(IMAGE_TYPES)})")
    enc = msg.encoding.lower()
    ch = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4, "mono8": 1}.get(enc)
    if ch is None:
        raise _Reject(f"image_encoding: {topic}: encoding {msg.encoding!r} not supported "
                      "(rgb8, bgr8, rgba8, bgra8, mono8)")
    buf = np.frombuffer(bytes(msg.data), np.uint8).reshape(msg.height, msg.step)
    img = buf[:, : msg.width * ch].reshape(msg.height, msg.width, ch)
    if ch == 1:
        return np.repeat(img, 3, axis=2)
    img = img[..., :3]
    return np.ascontiguousarray(img[..., ::-1] if enc.startswith("bgr") else img)


# -- reading one bag ------------------------------------------------------------------------


def _routes(spec: McapSpec) -> dict[str, list[tuple[str, Any]]]:
    """topic -> [(key, stream spec or None)] for every mapped topic."""
    routes: dict[str, list[tuple[str, Any]]] = {}
    for role in ("state", "action"):
        for i, st in enumerate(getattr(spec, role)):
            routes.setdefault(st.topic, []).append((f"{role}.{i}", st))
    for cam, topic in spec.cameras.items():
        routes.setdefault(topic, []).append((f"camera.{cam}", None))
    for key, topic in (("task", spec.task_topic), ("marker", spec.marker_topic)):
        if topic:
            routes.setdefault(topic, []).append((key, None))
    return routes


def _check_topics(bag: Path, routes: dict, types: dict[str, str]) -> None:
    missing = [t for t in routes if t not in types]
    if missing:
        raise _Reject(f"topic_missing: {bag}: no topic {', '.join(missing)} (the bag has: "
                      f"{', '.join(sorted(types)) or 'no topics'})")


def _topic_types(bag: Path) -> tuple[dict[str, str], dict]:
    types, meta = {}, {}
    for path in bag_files(bag):
        chans, m, _ = channels_and_metadata(path)
        meta.update(m)
        for ch, schema in chans:
            types[ch.topic] = ros_type(schema.name) if schema else "?"
    return types, meta


def read_series(bag: Path, spec: McapSpec) -> tuple[dict[str, Series], dict]:
    """Every mapped stream of one bag (raises ``_Reject`` for a bag-level rejection)."""
    routes = _routes(spec)
    types, meta = _topic_types(bag)
    _check_topics(bag, routes, types)
    series: dict[str, Series] = {k: Series() for r in routes.values() for k, _ in r}
    for channel, message, msg in iter_decoded(bag, routes):
        type_ = types[channel.topic]
        for key, st in routes[channel.topic]:
            s = series[key]
            if st is not None:
                got = vector_of(st, type_, msg, s)
                if got is None:
                    continue
                value, stamped = got
            elif key.startswith("camera."):
                value, stamped = image_of(type_, msg, channel.topic), msg
            else:
                value, stamped = str(getattr(msg, "data", "")), msg
            s.stamps.append(_stamp(stamped, message.log_time, spec.stamp))
            s.values.append(value)
            s.log_times.append(message.log_time)
    for s in series.values():
        s.by_log_time()
    return series, meta


# -- episodes -------------------------------------------------------------------------------


def _windows(series: dict[str, Series], spec: McapSpec) -> list[tuple[int, int, str | None]]:
    """(start_ns, end_ns exclusive, marker text) of each episode in one bag."""
    data = [np.asarray(s.stamps, np.int64) for k, s in series.items()
            if k.split(".")[0] in ("state", "action", "camera") and s.stamps]
    if not data:
        return []
    allst = np.sort(np.concatenate(data))
    end = int(allst[-1]) + 1
    if spec.split == "marker":
        m = series["marker"]
        starts = sorted(zip(m.stamps, m.values, strict=True))
        return [(int(t), int(starts[i + 1][0]) if i + 1 < len(starts) else end, text or None)
                for i, (t, text) in enumerate(starts)]
    if spec.split == "gap":
        cut = np.flatnonzero(np.diff(allst) > spec.gap_s * 1e9)
        bounds = [int(allst[0])] + [int(allst[i + 1]) for i in cut] + [end]
        return [(bounds[i], bounds[i + 1], None) for i in range(len(bounds) - 1)]
    return [(int(allst[0]), end, None)]


def _slice(s: Series, a: int, b: int) -> tuple[np.ndarray, list[Any]]:
    st, vals = s.arrays()
    keep = np.flatnonzero((st >= a) & (st < b))
    return st[keep], [vals[i] for i in keep]


def _check_stream(name: str, st: np.ndarray, t1: int, tol_ns: float) -> None:
    back = np.flatnonzero(np.diff(st) < 0)
    if back.size:
        i = int(back[0])
        raise _Reject(f"non_monotonic_stamps: {name}: stamp goes back "
                      f"{(st[i] - st[i + 1]) * 1e-9:.3f} s at message {i + 1}")
    gaps = np.diff(st)
    if gaps.size and gaps.max() > tol_ns:
        i = int(gaps.argmax())
        raise _Reject(f"stamp_gap: {name}: {gaps[i] * 1e-9:.3f} s without a message after "
                      f"{(st[i] - st[0]) * 1e-9:.3f} s (tolerance {tol_ns * 1e-9:.3f} s)")
    if t1 - st[-1] > tol_ns:
        raise _Reject(f"topic_stopped_early: {name}: last message {(t1 - st[-1]) * 1e-9:.3f} s "
                      f"before the episode ends (tolerance {tol_ns * 1e-9:.3f} s)")


def _nearest(st: np.ndarray, grid: np.ndarray) -> np.ndarray:
    j = np.clip(np.searchsorted(st, grid), 1, len(st) - 1) if len(st) > 1 else \
        np.zeros(len(grid), np.int64)
    if len(st) == 1:
        return j
    prev_closer = (grid - st[j - 1]) <= (st[j] - grid)
    return np.where(prev_closer, j - 1, j)


def _images(cam: str, st: np.ndarray, vals: list, grid: np.ndarray, tol_ns: float) -> list:
    from finevla_pipeline.sources.writer import image_size

    _check_stream(f"camera {cam}", st, int(st[-1]), float("inf"))
    idx = _nearest(st, grid)
    off = np.abs(st[idx] - grid)
    if off.max() > tol_ns:
        k = int(off.argmax())
        raise _Reject(f"image_gap: camera {cam}: no image within {tol_ns * 1e-9:.3f} s of "
                      f"frame {k} ({(grid[k] - grid[0]) * 1e-9:.3f} s; nearest "
                      f"{off[k] * 1e-9:.3f} s away)")
    picked = [vals[i] for i in idx]
    first = image_size(picked[0])
    for k in sorted({int(i) for i in idx}):
        size = image_size(vals[k])
        if size != first:
            raise _Reject(f"image_size_changed: camera {cam}: {first[1]}x{first[0]} -> "
                          f"{size[1]}x{size[0]} at image {k}")
    return picked


def _hold(st: np.ndarray, vals: list, grid: np.ndarray) -> np.ndarray:
    idx = np.searchsorted(st, grid, side="right") - 1
    return np.stack([vals[i] for i in idx]).reshape(len(grid), -1)


@dataclass(frozen=True)
class _Window:
    origin: str
    a: int
    b: int
    task: str | None


def resample(series: dict[str, Series], w: _Window, spec: McapSpec) -> Episode:
    """One episode on the fps grid (raises ``_Reject`` with the reason)."""
    tol = (spec.state_tolerance_s or 5.0 / spec.fps) * 1e9
    img_tol = (spec.image_tolerance_s or 1.0 / spec.fps) * 1e9
    vec_keys = [k for k in series if k.startswith(("state.", "action."))]
    cam_keys = [k for k in series if k.startswith("camera.")]
    parts = {k: _slice(series[k], w.a, w.b) for k in vec_keys + cam_keys}
    empty = [k for k, (st, _) in parts.items() if len(st) == 0]
    if empty:
        raise _Reject(f"empty_episode: {', '.join(_topic_of(k, spec) for k in empty)}: no "
                      "messages in the episode")
    t0 = max(int(st[0]) for st, _ in parts.values())
    t1 = max(int(st[-1]) for st, _ in parts.values())
    n = int(np.floor((t1 - t0) * spec.fps * 1e-9 + 1e-6)) + 1
    if n < 2:
        raise _Reject(f"empty_episode: {w.origin}: shorter than two frames at {spec.fps} fps")
    grid = t0 + np.round(np.arange(n) * 1e9 / spec.fps).astype(np.int64)
    vec = {}
    for k in vec_keys:
        st, vals = parts[k]
        _check_stream(_topic_of(k, spec), st, t1, tol)
        vec[k] = _hold(st, vals, grid)
    images = {k.split(".", 1)[1]: _images(k.split(".", 1)[1], *parts[k], grid, img_tol)
              for k in cam_keys}
    state = np.concatenate([vec[f"state.{i}"] for i in range(len(spec.state))], axis=1)
    action = np.concatenate([vec[f"action.{i}"] for i in range(len(spec.action))], axis=1) \
        if spec.action else zoh_next_state(state)
    names = {k: _names(k, series[k], vec[k].shape[1], spec) for k in vec_keys}
    s_names = [n for i in range(len(spec.state)) for n in names[f"state.{i}"]]
    a_names = [n for i in range(len(spec.action)) for n in names[f"action.{i}"]] \
        if spec.action else [f"next.{n}" for n in s_names]
    return Episode(origin=w.origin, task=w.task or "", state=state, action=action,
                   images=images, start_s=t0 * 1e-9, state_names=s_names, action_names=a_names)


def _names(key: str, s: Series, width: int, spec: McapSpec) -> list[str]:
    """Dimension names: joint names, ``<topic>.x .. qw`` for poses, ``<topic>.<i>``."""
    if s.names is not None and len(s.names) == width:
        return list(s.names)
    base = _topic_of(key, spec).strip("/").replace("/", ".")
    if s.pose:
        return [f"{base}.{n}" for n in POSE_NAMES]
    return [f"{base}.{i}" for i in range(width)]


def _topic_of(key: str, spec: McapSpec) -> str:
    role, _, rest = key.partition(".")
    if role == "camera":
        return spec.cameras[rest]
    return getattr(spec, role)[int(rest)].topic


def _task(series: dict[str, Series], spec: McapSpec, bag: Path, meta: dict, a: int,
          marker: str | None) -> str:
    if spec.task:
        return spec.task
    if spec.task_topic:
        st, vals = series["task"].arrays()
        before = np.flatnonzero(st <= a)
        pick = int(before[-1]) if before.size else (0 if len(st) else None)
        if pick is not None and vals[pick]:
            return str(vals[pick])
        raise _Reject(f"task_missing: {bag}: no message on {spec.task_topic}")
    if spec.task_metadata:
        value = bag_metadata_value(bag, spec.task_metadata, meta)
        if value:
            return value
        raise _Reject(f"task_missing: {bag}: no metadata key {spec.task_metadata!r}")
    if marker:
        return marker
    raise _Reject(f"task_missing: {bag}: set task, task_topic or task_metadata")


def bag_episodes(bag: Path, spec: McapSpec, label: str) -> Iterator[Episode | Rejected]:
    """The episodes of one bag, each converted or rejected."""
    try:
        series, meta = read_series(bag, spec)
        windows = _windows(series, spec)
    except (_Reject, TruncatedBag) as err:
        code = "truncated_bag: " if isinstance(err, TruncatedBag) else ""
        yield Rejected(label, f"{code}{err}")
        return
    except McapSourceError as err:
        raise McapSourceError(str(err) if str(bag) in str(err) else f"{bag}: {err}") from None
    if not windows:
        yield Rejected(label, f"empty_episode: {bag}: no messages on the mapped topics")
    for i, (a, b, marker) in enumerate(windows):
        origin = label if len(windows) == 1 and spec.split == "bag" else f"{label}#{i}"
        try:
            task = _task(series, spec, bag, meta, a, marker)
            yield resample(series, _Window(origin, a, b, task), spec)
        except _Reject as err:
            yield Rejected(origin, str(err))


def _digest(bags: list[Path], spec: McapSpec, repo_id: str) -> str:
    files = [[str(f), file_hash(f)] for b in bags for f in bag_files(b)]
    return content_hash("mcap", repo_id, spec.model_dump(mode="json"), files)


def _layout(spec: McapSpec) -> Any:
    from finevla_pipeline.sources.writer import image_size

    def layout_of(ep: Episode) -> Layout:
        fps = round(spec.fps)
        cams = {c: image_size(v[0]) for c, v in ep.images.items()}
        return Layout(fps=fps, state_dim=ep.state.shape[1], action_dim=ep.action.shape[1],
                      cameras=cams, robot_type="ros2", state_names=ep.state_names,
                      action_names=ep.action_names)
    return layout_of


def prepare_mcap(path: str | os.PathLike[str], spec: McapSpec, out_dir: str | os.PathLike[str],
                 repo_id: str, where: str = "") -> Path:
    """Convert every bag under ``path`` into one LeRobot v3.0 dataset at ``out_dir`` (cached
    by the bags' content hash and the topic map)."""
    from finevla_pipeline.sources.writer import is_current

    if abs(spec.fps - round(spec.fps)) > 1e-9:
        raise McapSourceError(f"{where}: mcap.fps: LeRobot needs an integer fps, got {spec.fps}")
    bags = list_bags(Path(path))
    digest = _digest(bags, spec, repo_id)
    if is_current(Path(out_dir), digest):
        return Path(out_dir)
    root = Path(path)

    def items() -> Iterator[Episode | Rejected]:
        from tqdm import tqdm

        for bag in tqdm(bags, desc=f"mcap {root.name}", unit="bag", disable=len(bags) < 4):
            label = str(bag.relative_to(root)) if bag != root else bag.name
            yield from bag_episodes(bag, spec, label)
    return write_dataset(out_dir, items(), _layout(spec), repo_id, digest,
                         where or str(root))
