"""``format: hdf5``: demonstration files (h5py) -> a LeRobot v3.0 dataset.

Three layouts, detected by probing keys (or named with ``hdf5.layout``):

- ``robomimic`` (also LIBERO): ``/data/demo_N/{obs/<key>, actions}``; the task is LIBERO's
  ``problem_info["language_instruction"]`` (an attribute of ``/data``), else robomimic's
  ``env_args["env_name"]``. 20 fps.
- ``aloha`` (ALOHA / ACT): one episode per file, ``/observations/qpos``,
  ``/observations/images/<cam>`` (raw ``(T, H, W, 3)`` uint8, or JPEG rows padded with zeros
  when the root attribute ``compress`` is set), ``/action``. 50 fps.
- ``maniskill`` (``mani_skill.utils.wrappers.RecordEpisode``): ``trajectory.h5`` with
  ``/traj_N/{obs, actions}`` and ``trajectory.json`` beside it (the env id is the task).
  ``obs`` holds one more row than ``actions`` (the observation after the last action); the
  last row is dropped. 20 fps unless ``hdf5.fps`` says otherwise.

``hdf5.state`` / ``action`` / ``cameras`` list keys relative to one episode's group; each
layout has defaults (see :func:`default_keys`). A missing key, keys of different lengths or an
empty demo rejects that episode with its reason; a file matching no layout fails naming what
it holds.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from finevla_pipeline.config import Hdf5Spec
from finevla_pipeline.sources.writer import Episode, Layout, Rejected, image_size, write_dataset
from finevla_pipeline.storage import content_hash, file_hash

LAYOUT_FPS = {"robomimic": 20.0, "aloha": 50.0, "maniskill": 20.0}
H5_SUFFIXES = (".h5", ".hdf5", ".he5")
LIBERO_STATE = ("obs/joint_states", "obs/ee_states", "obs/gripper_states")
ROBOMIMIC_STATE = ("obs/robot0_joint_pos", "obs/robot0_eef_pos", "obs/robot0_eef_quat",
                   "obs/robot0_gripper_qpos")


class Hdf5SourceError(RuntimeError):
    """An HDF5 input that cannot be used; the message names the file and key."""


class _Reject(Exception):
    pass


def h5_files(path: Path) -> list[Path]:
    path = Path(path)
    if path.is_file():
        return [path]
    if not path.is_dir():
        raise Hdf5SourceError(f"{path}: not found")
    files = sorted(p for p in path.rglob("*") if p.suffix in H5_SUFFIXES and p.is_file())
    if not files:
        raise Hdf5SourceError(f"{path}: no .h5/.hdf5 files found")
    return files


def _top_keys(f) -> list[str]:
    out = []
    f.visit(lambda name: out.append(name) if name.count("/") < 2 else None)
    return out[:40]


def detect_layout(f, path: Path) -> str:
    """``robomimic`` | ``aloha`` | ``maniskill`` from the keys of an open file."""
    import h5py

    data = f.get("data")
    if isinstance(data, h5py.Group) and any(k.startswith("demo") for k in data):
        return "robomimic"
    if "observations" in f and "qpos" in f["observations"] and "action" in f:
        return "aloha"
    if any(k.startswith("traj_") for k in f):
        return "maniskill"
    raise Hdf5SourceError(
        f"{path}: matches no HDF5 layout (robomimic/LIBERO: data/demo_N/obs + actions; "
        f"ALOHA/ACT: observations/qpos + action; ManiSkill: traj_N); found: "
        f"{', '.join(_top_keys(f)) or 'nothing'}")


def episode_groups(f, layout: str) -> list[str]:
    if layout == "robomimic":
        demos = [k for k in f["data"] if k.startswith("demo")]
        return [f"data/{k}" for k in sorted(demos, key=_num)]
    if layout == "maniskill":
        return sorted((k for k in f if k.startswith("traj_")), key=_num)
    return ["/"]


def _num(name: str) -> tuple[int, str]:
    digits = "".join(c for c in name.rsplit("_", 1)[-1] if c.isdigit())
    return (int(digits) if digits else -1, name)


def _image_keys(g, prefix: str = "") -> list[str]:
    import h5py

    out = []
    for k, v in g.items():
        if isinstance(v, h5py.Dataset) and v.dtype == np.uint8 and v.ndim == 4 \
                and v.shape[-1] == 3:
            out.append(prefix + k)
    return sorted(out)


def default_keys(g, layout: str) -> tuple[list[str], list[str], dict[str, str]]:
    """(state keys, action keys, {camera: key}) a layout uses when the config names none."""
    import h5py

    if layout == "aloha":
        imgs = g.get("observations/images")
        cams = {k: f"observations/images/{k}" for k in imgs} if imgs is not None else {}
        return ["observations/qpos"], ["action"], cams
    if layout == "maniskill":
        obs = g.get("obs")
        if isinstance(obs, h5py.Group):
            state = [k for k in ("obs/agent/qpos", "obs/extra/tcp_pose") if k in g]
        else:
            state = ["obs"]
        return state, ["actions"], {}
    obs = g.get("obs")
    have = set(obs.keys()) if obs is not None else set()
    for keys in (LIBERO_STATE, ROBOMIMIC_STATE):
        if all(k.split("/", 1)[1] in have for k in keys):
            state = list(keys)
            break
    else:
        state = [f"obs/{k}" for k in sorted(have) if k not in _image_names(obs)]
    cams = {k.rsplit("_", 1)[0] if k.endswith(("_rgb", "_image")) else k: f"obs/{k}"
            for k in _image_keys(obs)} if obs is not None else {}
    return state, ["actions"], cams


def _image_names(obs) -> set[str]:
    return set(_image_keys(obs)) if obs is not None else set()


@dataclass(frozen=True)
class FileInfo:
    path: Path
    layout: str
    task: str | None
    compressed: bool
    state: list[str]  # the keys every episode of the file is read with
    action: list[str]
    cameras: dict[str, str]


def _attr_json(g, name: str) -> dict:
    raw = g.attrs.get(name)
    if raw is None:
        return {}
    try:
        return json.loads(raw.decode() if isinstance(raw, bytes) else str(raw))
    except (json.JSONDecodeError, UnicodeDecodeError):
        return {}


def file_task(f, layout: str, path: Path) -> str | None:
    """The task a file records: LIBERO instruction, robomimic env name, ManiSkill env id."""
    if layout == "robomimic":
        info = _attr_json(f["data"], "problem_info")
        if info.get("language_instruction"):
            return str(info["language_instruction"])
        env = _attr_json(f["data"], "env_args").get("env_name")
        return str(env) if env else None
    if layout == "maniskill":
        meta = path.with_suffix(".json")
        if meta.is_file():
            env = json.loads(meta.read_text()).get("env_info", {}).get("env_id")
            return str(env) if env else None
    return None


def _read_key(g, key: str, where: str) -> np.ndarray:
    import h5py

    node = g.get(key)
    if not isinstance(node, h5py.Dataset):
        have = ", ".join(sorted(g.keys())) if isinstance(g, h5py.Group) else ""
        what = "a group, not a dataset" if node is not None else "not found"
        raise _Reject(f"key_missing: {where}: {key} {what} (the group has: {have})")
    arr = np.asarray(node[()], dtype=np.float64)
    if arr.ndim == 0:
        raise _Reject(f"key_missing: {where}: {key} is a scalar, not per-frame rows")
    return arr.reshape(arr.shape[0], int(np.prod(arr.shape[1:], dtype=np.int64)))


def _read_vectors(g, keys: list[str], where: str) -> list[np.ndarray]:
    if not keys:
        raise _Reject(f"key_missing: {where}: no keys to read (set hdf5.state/action)")
    return [_read_key(g, k, where) for k in keys]


def _read_images(g, key: str, where: str, compressed: bool, f) -> list[np.ndarray | bytes]:
    import h5py

    node = g.get(key)
    if not isinstance(node, h5py.Dataset):
        raise _Reject(f"key_missing: {where}: camera key {key} not found")
    if compressed and node.ndim == 2:  # ACT: one padded JPEG per row
        return [bytes(row.tobytes()) for row in node[()]]
    if node.ndim != 4 or node.shape[-1] != 3:
        raise _Reject(f"image_shape: {where}: {key} has shape {node.shape}, expected "
                      "(T, H, W, 3) uint8 or compressed rows")
    return list(node[()].astype(np.uint8))


def _lengths(where: str, named: dict[str, int], maniskill: bool) -> int:
    """The episode length all keys agree on (ManiSkill obs may be one longer)."""
    n = min(named.values())
    if n == 0:
        raise _Reject(f"empty_episode: {where}: {', '.join(k for k, v in named.items() if v == 0)}"
                      " has no rows")
    bad = {k: v for k, v in named.items() if v != n and not (maniskill and v == n + 1)}
    if bad:
        raise _Reject(f"length_mismatch: {where}: rows per key "
                      f"{', '.join(f'{k}={v}' for k, v in named.items())}")
    return n


def read_episode(f, group: str, info: FileInfo, spec: Hdf5Spec, label: str) -> Episode:
    g = f[group]
    where = f"{info.path}:{'/' + group.strip('/') if group != '/' else '/'}"
    s_keys, a_keys, cams = info.state, info.action, info.cameras
    states = _read_vectors(g, s_keys, where)
    actions = _read_vectors(g, a_keys, where)
    images = {c: _read_images(g, k, where, info.compressed, f) for c, k in cams.items()}
    named = {k: len(a) for k, a in zip(s_keys + a_keys, states + actions, strict=True)}
    named.update({cams[c]: len(v) for c, v in images.items()})
    n = _lengths(where, named, info.layout == "maniskill")
    for cam, frames in images.items():
        sizes = {image_size(frames[i]) for i in (0, n // 2, n - 1)}
        if len(sizes) > 1:
            raise _Reject(f"image_size_changed: {where}: camera {cam} frames differ in size "
                          f"{sorted(sizes)}")
    task = spec.task or info.task
    if not task:
        raise _Reject(f"task_missing: {where}: the file records no task; set hdf5.task")
    return Episode(origin=label, task=task,
                   state=np.concatenate([a[:n] for a in states], axis=1),
                   action=np.concatenate([a[:n] for a in actions], axis=1),
                   images={c: v[:n] for c, v in images.items()})


def _file_info(f, path: Path, layout: str, first: str, spec: Hdf5Spec) -> FileInfo:
    """The file's keys: the config's, else the layout's defaults as the first episode shows
    them (so an episode lacking a key is rejected, not read with other keys)."""
    d_state, d_action, d_cams = default_keys(f[first], layout)
    return FileInfo(path, layout, file_task(f, layout, path), bool(f.attrs.get("compress", False)),
                    spec.state if spec.state is not None else d_state,
                    spec.action if spec.action is not None else d_action,
                    spec.cameras if spec.cameras is not None else d_cams)


def file_episodes(path: Path, spec: Hdf5Spec, label: str) -> Iterator[Episode | Rejected]:
    import h5py

    try:
        f = h5py.File(path, "r")
    except OSError as err:
        raise Hdf5SourceError(f"{path}: not a readable HDF5 file: {err}") from None
    with f:
        layout = detect_layout(f, path) if spec.layout == "auto" else spec.layout
        groups = episode_groups(f, layout)
        if not groups:
            yield Rejected(label, f"empty_episode: {path}: no demos in the file")
            return
        info = _file_info(f, path, layout, groups[0], spec)
        for group in groups:
            origin = label if group == "/" else f"{label}:{group}"
            try:
                yield read_episode(f, group, info, spec, origin)
            except _Reject as err:
                yield Rejected(origin, str(err))


def _fps(spec: Hdf5Spec, first: Path) -> int:
    import h5py

    if spec.fps is not None:
        return round(spec.fps)
    layout = spec.layout
    if layout == "auto":
        with h5py.File(first, "r") as f:
            layout = detect_layout(f, first)
    return int(LAYOUT_FPS[layout])


def prepare_hdf5(path: str | os.PathLike[str], spec: Hdf5Spec, out_dir: str | os.PathLike[str],
                 repo_id: str, where: str = "") -> Path:
    """Convert every HDF5 file under ``path`` into one LeRobot v3.0 dataset at ``out_dir``
    (cached by the files' content hash and the source settings)."""
    from finevla_pipeline.sources.writer import is_current

    root = Path(path)
    files = h5_files(root)
    side = [p.with_suffix(".json") for p in files if p.with_suffix(".json").is_file()]
    digest = content_hash("hdf5", repo_id, spec.model_dump(mode="json"),
                          [[str(p), file_hash(p)] for p in files + side])
    if is_current(Path(out_dir), digest):
        return Path(out_dir)
    fps = _fps(spec, files[0])

    def items() -> Iterator[Episode | Rejected]:
        from tqdm import tqdm

        for p in tqdm(files, desc=f"hdf5 {root.name}", unit="file", disable=len(files) < 4):
            yield from file_episodes(p, spec, str(p.relative_to(root)) if p != root else p.name)

    def layout_of(ep: Episode) -> Layout:
        return Layout(fps=fps, state_dim=ep.state.shape[1], action_dim=ep.action.shape[1],
                      cameras={c: image_size(v[0]) for c, v in ep.images.items()},
                      robot_type="hdf5")
    return write_dataset(out_dir, items(), layout_of, repo_id, digest, where or str(root))
