"""``finevla sources inspect PATH``: what a source holds, and a source block to start from.

Detects the format (a LeRobot dataset, ROS 2 bags in MCAP storage, HDF5 demonstration
files), prints its topics or keys with types, shapes, counts and rates, then a suggested
``sources:`` entry (field map included) to paste into ``finevla.yaml``. Reading is complete
for MCAP (every message is decoded, so counts and time ranges are exact); HDF5 and LeRobot
are read from their metadata and first episode.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from finevla_pipeline.sources.suggest import suggest_from_names

STATE_HINTS = ("joint_states", "state", "pose", "odom", "gripper")
ACTION_HINTS = ("cmd", "command", "target", "goal", "action", "desired")
TASK_HINTS = ("task", "instruction", "prompt", "language")


@dataclass
class Report:
    """What inspect found: a format, human-readable rows and the suggested source block."""

    path: Path
    format: str
    summary: list[str] = field(default_factory=list)
    rows: list[list[str]] = field(default_factory=list)
    block: dict[str, Any] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)


def detect_format(path: Path) -> str:
    from finevla_pipeline.sources.hdf5 import H5_SUFFIXES
    from finevla_pipeline.sources.mcap_read import is_bag_dir

    if (path / "meta" / "info.json").is_file():
        return "lerobot"
    if path.is_file():
        if path.suffix == ".mcap":
            return "mcap"
        if path.suffix in H5_SUFFIXES:
            return "hdf5"
    if is_bag_dir(path) or (path.is_dir() and any(path.glob("*.mcap"))) or (
            path.is_dir() and any(p for p in path.iterdir() if is_bag_dir(p))):
        return "mcap"
    if path.is_dir() and any(p.suffix in H5_SUFFIXES for p in path.rglob("*")):
        return "hdf5"
    raise ValueError(f"{path}: not a LeRobot dataset (meta/info.json), ROS 2 bag (.mcap, "
                     "rosbag2 directory) or HDF5 file (.h5/.hdf5)")


def source_name(path: Path) -> str:
    name = re.sub(r"[^A-Za-z0-9_.-]+", "_", path.stem if path.is_file() else path.name)
    return name.lstrip(".-") or "source"


# -- MCAP ---------------------------------------------------------------------------------


def _first_messages(bag: Path, topics: list[str]) -> dict[str, Any]:
    from finevla_pipeline.sources.mcap_read import iter_decoded

    first: dict[str, Any] = {}
    for channel, _message, msg in iter_decoded(bag, topics):
        first.setdefault(channel.topic, msg)
        if len(first) == len(topics):
            break
    return first


def _mcap_shape(type_: str, msg: Any) -> str:
    if msg is None:
        return ""
    if type_ == "sensor_msgs/JointState":
        return f"{len(msg.name)} joints: {', '.join(msg.name)}"
    if type_ == "sensor_msgs/Image":
        return f"{msg.width}x{msg.height} {msg.encoding}"
    if type_ == "sensor_msgs/CompressedImage":
        from finevla_pipeline.sources.writer import image_size

        h, w = image_size(bytes(msg.data))
        return f"{w}x{h} {msg.format}"
    if hasattr(msg, "data") and isinstance(msg.data, list | tuple | bytes):
        return f"{len(msg.data)} values"
    if type_ == "std_msgs/String":
        return repr(str(msg.data)[:60])
    return ""


def _stream_for(topic: str, type_: str, msg: Any) -> list[dict]:
    """State/action streams a topic suggests (a JointState splits arm joints and fingers)."""
    if type_ == "sensor_msgs/JointState" and msg is not None:
        names = list(msg.name)
        grip = [n for n in names if any(w in n.lower() for w in ("finger", "gripper"))]
        joints = [n for n in names if n not in grip]
        out = [{"topic": topic, "names": joints}] if joints else []
        return out + ([{"topic": topic, "names": grip[:1]}] if grip else [])
    if type_ in ("std_msgs/Float64MultiArray", "std_msgs/Float32MultiArray") and msg is not None:
        return [{"topic": topic, "width": len(msg.data)}]
    return [{"topic": topic}]


def _stream_names(st: dict, type_: str) -> list[str]:
    if st.get("names"):
        return list(st["names"])
    if type_ in ("geometry_msgs/PoseStamped", "geometry_msgs/Pose",
                 "geometry_msgs/TransformStamped"):
        base = st["topic"].strip("/").replace("/", "_")
        return [f"{base}_{s}" for s in ("x", "y", "z", "qx", "qy", "qz", "qw")]
    width = st.get("width", 1)
    base = st["topic"].strip("/").replace("/", "_")
    return [f"{base}_{i}" for i in range(width)]


def inspect_mcap(path: Path) -> Report:
    from finevla_pipeline.sources.mcap import ARRAY_TYPES, IMAGE_TYPES, POSE_TYPES, SCALAR_TYPES
    from finevla_pipeline.sources.mcap_read import bag_info, list_bags, ros_type

    bags = list_bags(path)
    rep = Report(path, "mcap")
    info = bag_info(bags[0])
    span = ((info.end_ns or 0) - (info.start_ns or 0)) * 1e-9
    scan = "yes" if info.has_summary else "no (linear scan)"
    rep.summary += [f"bags: {len(bags)} (showing {bags[0].name})",
                    f"files: {', '.join(f.name for f in info.files)}; summary section: {scan}",
                    f"messages: {info.message_count}, all decoded: {info.decoded}",
                    f"log time: {info.start_ns} .. {info.end_ns} ns ({span:.3f} s)"]
    if info.metadata:
        rep.summary.append(f"metadata records: {json.dumps(info.metadata)[:200]}")
    first = _first_messages(bags[0], [t for t, ti in info.topics.items() if ti.count])
    state, action, cams, task_topic, names = [], [], {}, None, {"state": [], "action": []}
    for t, ti in sorted(info.topics.items()):
        rt, msg = ros_type(ti.type), first.get(t)
        rate = f"{ti.rate_hz:.1f} Hz" if ti.rate_hz else "-"
        span = f"{(ti.first_ns - info.start_ns) * 1e-9:.3f}-{(ti.last_ns - info.start_ns) * 1e-9:.3f} s" \
            if ti.first_ns is not None else "-"
        rep.rows.append([t, ti.type, ti.encoding, str(ti.count), rate, span, _mcap_shape(rt, msg)])
        low = t.lower()
        if rt in IMAGE_TYPES and ti.count:
            cams[re.sub(r"[^a-z0-9]+", "_", low.replace("image_raw", "").replace("compressed", "")).strip("_") or "cam"] = t
        elif rt == "std_msgs/String" and any(h in low for h in TASK_HINTS):
            task_topic = t
        elif rt in ("sensor_msgs/JointState", "tf2_msgs/TFMessage", *POSE_TYPES, *ARRAY_TYPES,
                    *SCALAR_TYPES) and ti.count and rt != "tf2_msgs/TFMessage":
            role = "action" if any(h in low for h in ACTION_HINTS) else "state"
            for st in _stream_for(t, rt, msg):
                (action if role == "action" else state).append(st)
                names[role] += _stream_names(st, rt)
    block: dict[str, Any] = {"name": source_name(path), "format": "mcap", "path": str(path)}
    rates = [ti.rate_hz for ti in info.topics.values() if ti.rate_hz]
    fps = 30
    if cams:
        cam_rates = [info.topics[c].rate_hz for c in cams.values() if info.topics[c].rate_hz]
        fps = round(min(cam_rates)) if cam_rates else fps
    elif rates:
        fps = int(min(30, round(max(rates))))
    mc: dict[str, Any] = {"fps": fps, "state": state or [{"topic": "/joint_states"}]}
    if action:
        mc["action"] = action
    else:
        rep.notes.append("no command topic found: the action is the next state (state[t+1])")
    if cams:
        mc["cameras"] = cams
    if task_topic:
        mc["task_topic"] = task_topic
    else:
        mc["task"] = "describe the task here"
    if len(bags) == 1 and info.end_ns and info.start_ns and \
            (info.end_ns - info.start_ns) > 120e9:
        mc["split"], mc["gap_s"] = "gap", 1.0
        rep.notes.append("one long bag: split by gaps of 1 s (or use a marker topic)")
    block["mcap"] = mc
    fm, notes = suggest_from_names(names["state"], names["action"] or None,
                                   len(names["state"]), len(names["action"]) or len(names["state"]))
    _attach_field_map(block, fm)
    rep.block, rep.notes = block, rep.notes + notes
    if not state:
        rep.notes.append("no JointState/pose/array topic found: the state streams are a "
                         "placeholder; map the robot's topics by hand")
    return rep


def _attach_field_map(block: dict, fm: dict) -> None:
    if not fm:
        return
    if "preset" in fm:
        block["preset"] = fm["preset"]
    else:
        block["field_map"] = fm


# -- HDF5 ---------------------------------------------------------------------------------


def inspect_hdf5(path: Path) -> Report:
    import h5py

    from finevla_pipeline.sources.hdf5 import (
        LAYOUT_FPS,
        default_keys,
        detect_layout,
        episode_groups,
        file_task,
        h5_files,
    )

    files = h5_files(path)
    rep = Report(path, "hdf5")
    with h5py.File(files[0], "r") as f:
        layout = detect_layout(f, files[0])
        groups = episode_groups(f, layout)
        g = f[groups[0]] if groups else f
        rep.summary += [f"files: {len(files)} (showing {files[0].name})",
                        f"layout: {layout}; episodes in this file: {len(groups)}",
                        f"task recorded: {file_task(f, layout, files[0])!r}"]
        g.visititems(lambda name, obj: rep.rows.append(
            [f"{groups[0].strip('/')}/{name}".strip("/"), str(obj.dtype), str(obj.shape)])
            if isinstance(obj, h5py.Dataset) else None)
        state, action, cams = default_keys(g, layout)
        dims = {k: int(g[k].shape[1]) if g[k].ndim > 1 else 1 for k in state + action if k in g}
        attrs = {k: str(v)[:120] for k, v in f.attrs.items()}
        if layout == "robomimic":
            attrs.update({f"data.{k}": str(v)[:120] for k, v in f["data"].attrs.items()})
        task = file_task(f, layout, files[0])
    if attrs:
        rep.summary.append(f"attributes: {json.dumps(attrs)[:400]}")
    h5: dict[str, Any] = {"layout": layout, "state": state, "action": action,
                          "fps": LAYOUT_FPS[layout]}
    if cams:
        h5["cameras"] = cams
    if not task:
        h5["task"] = "describe the task here"
    block: dict[str, Any] = {"name": source_name(path), "format": "hdf5", "path": str(path),
                             "hdf5": h5}
    s_dim = sum(dims.get(k, 0) for k in state)
    a_dim = sum(dims.get(k, 0) for k in action)
    preset = _hdf5_preset(layout, state, s_dim, a_dim)
    if preset:
        block["preset"] = preset
        rep.notes.append(f"the {preset} preset fits these keys ({s_dim} state, {a_dim} action)")
    else:
        names = [f"{k.rsplit('/', 1)[-1]}_{i}" for k in state for i in range(dims.get(k, 0))]
        fm, notes = suggest_from_names(names, None, s_dim, a_dim)
        _attach_field_map(block, fm)
        rep.notes += notes
    if layout == "maniskill":
        rep.notes.append("ManiSkill recordings do not store the control rate: set hdf5.fps "
                         "(the FineVLA suite runs at 10 Hz, ManiSkill's default is 20 Hz)")
    rep.block = block
    return rep


def _hdf5_preset(layout: str, state: list[str], s_dim: int, a_dim: int) -> str | None:
    if layout == "aloha" and s_dim == a_dim == 14:
        return "aloha_14"
    if layout == "robomimic" and "obs/joint_states" in state and s_dim == 15 and a_dim == 7:
        return "libero_panda"
    if layout == "maniskill" and state == ["obs/agent/qpos"] and s_dim == 9 and a_dim == 7:
        return "maniskill_record_panda"
    return None


# -- LeRobot ------------------------------------------------------------------------------


def inspect_lerobot(path: Path) -> Report:
    from finevla_pipeline.sources.lerobot import read_info

    info = read_info(path)
    rep = Report(path, "lerobot")
    rep.summary += [(f"codebase_version: {info.get('codebase_version')}, fps: {info.get('fps')}, "
                     f"robot_type: {info.get('robot_type')}"),
                    f"episodes: {info.get('total_episodes')}, frames: {info.get('total_frames')}"]
    feats = info.get("features", {})
    for key, ft in feats.items():
        names = ft.get("names")
        shown = "null" if names is None else json.dumps(names)[:100]
        rep.rows.append([key, str(ft.get("dtype")), str(tuple(ft.get("shape", ()))), shown])
    videos = [k for k, f in feats.items() if f.get("dtype") in ("video", "image")]
    block: dict[str, Any] = {"name": source_name(path), "format": "lerobot", "path": str(path)}
    if videos:
        block["main_camera"] = videos[0]
    state = feats.get("observation.state", {})
    action = feats.get("action", {})
    fm, notes = suggest_from_names(_flat_names(state.get("names")),
                                   _flat_names(action.get("names")),
                                   _width(state), _width(action))
    _attach_field_map(block, fm)
    rep.block, rep.notes = block, notes
    return rep


def _flat_names(names: Any) -> list[str] | None:
    if names is None:
        return None
    if isinstance(names, dict):  # v2.x style {"motors": [...]}
        names = next(iter(names.values()), None)
    if isinstance(names, list) and len(names) == 1 and isinstance(names[0], list):
        names = names[0]  # [[...]]: one axis of names
    return [str(n) for n in names] if isinstance(names, list) and names else None


def _width(ft: dict) -> int:
    shape = ft.get("shape") or [0]
    return int(shape[0])


# -- printing -----------------------------------------------------------------------------


def inspect_path(path: str | Path) -> Report:
    p = Path(path).expanduser().resolve()
    if not p.exists():
        raise ValueError(f"{p}: not found")
    fmt = detect_format(p)
    return {"mcap": inspect_mcap, "hdf5": inspect_hdf5, "lerobot": inspect_lerobot}[fmt](p)


def render(rep: Report) -> str:
    heads = {"mcap": ["topic", "type", "encoding", "messages", "rate", "time", "shape"],
             "hdf5": ["key", "dtype", "shape"], "lerobot": ["feature", "dtype", "shape", "names"]}
    rows = [heads[rep.format]] + rep.rows
    widths = [min(max(len(r[i]) for r in rows), 48) for i in range(len(rows[0]))]
    lines = [f"{rep.path}", f"format: {rep.format}"] + [f"  {s}" for s in rep.summary] + [""]
    for r in rows:
        lines.append("  " + "  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip())
    lines += ["", "suggested source block (paste under sources: in finevla.yaml):", ""]
    text = yaml.safe_dump([rep.block], sort_keys=False, default_flow_style=None, width=96)
    lines += ["  " + ln for ln in text.splitlines()]
    if rep.notes:
        lines += ["", "check:"] + [f"  - {n}" for n in rep.notes]
    return "\n".join(lines)


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="finevla sources")
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("inspect", help="detected format, topics/keys, a suggested source block")
    p.add_argument("path")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    args = ap.parse_args(argv)
    try:
        rep = inspect_path(args.path)
    except (ValueError, RuntimeError, OSError) as err:
        print(f"finevla sources inspect: {err}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps({"path": str(rep.path), "format": rep.format, "summary": rep.summary,
                          "rows": rep.rows, "block": rep.block, "notes": rep.notes}, indent=2))
    else:
        print(render(rep))
    return 0
