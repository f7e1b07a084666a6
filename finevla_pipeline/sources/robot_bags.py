"""Write robot-shaped ROS 2 bags (MCAP storage) with rosbags' own rosbag2 writer and the real
ROS 2 Humble message definitions (tests, benchmarks, the docs' examples).

A Panda-like arm: ``/joint_states`` (``sensor_msgs/msg/JointState``, 7 arm joints + 2
fingers), ``/eef_pose`` (``geometry_msgs/msg/PoseStamped``), ``/joint_command``
(``std_msgs/msg/Float64MultiArray``, 7 joint targets + gripper target), a camera
(``sensor_msgs/msg/CompressedImage`` JPEG, or raw ``sensor_msgs/msg/Image`` rgb8) and the
task on ``/task`` (``std_msgs/msg/String``). Motions are smooth closed-form curves; ``faults``
inject the bad inputs the converter must reject.
"""

from __future__ import annotations

import io
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

ARM_JOINTS = tuple(f"panda_joint{i}" for i in range(1, 8))
FINGERS = ("panda_finger_joint1", "panda_finger_joint2")
T0_NS = 1_700_000_000_000_000_000


@dataclass(frozen=True)
class BagSpec:
    seconds: float = 3.0
    joint_hz: float = 100.0
    camera_hz: float = 30.0
    image_size: tuple[int, int] = (96, 128)  # (height, width)
    compressed: bool = True
    camera: bool = True
    task: str | None = "pick up the red block"
    episodes: int = 1  # > 1: one bag holding several episodes, each started on /episode
    pause_s: float = 2.0  # silence between episodes of one bag
    seed: int = 0
    faults: tuple[str, ...] = ()  # non_monotonic, gap, stops_early, image_resize
    tf: bool = False  # also publish the EEF pose on /tf (panda_link0 -> panda_hand)
    metadata: dict[str, str] = field(default_factory=dict)


def _typestore():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE)


def _time(ts, ns: int):
    Time = ts.types["builtin_interfaces/msg/Time"]
    return Time(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))


def _header(ts, ns: int, frame: str = "panda_link0"):
    return ts.types["std_msgs/msg/Header"](stamp=_time(ts, ns), frame_id=frame)


def motion_scale(seed: int, episode: int) -> np.ndarray:
    """Per-joint amplitude factors of one recorded episode (demonstrations differ)."""
    return np.random.default_rng(1000 * seed + episode).uniform(0.6, 1.4, 7)


def joint_motion(t: np.ndarray, phase: float, close_at: float,
                 scale: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(T, 7) arm joints and (T,) finger opening (0.04 open .. 0 closed, closing around
    ``close_at`` seconds) at times ``t``."""
    amp = np.array([0.5, 0.4, 0.3, 0.6, 0.3, 0.5, 0.4]) * (1.0 if scale is None else scale)
    base = np.array([0.0, -0.5, 0.0, -2.0, 0.0, 1.6, 0.8])
    q = base + amp * np.sin(0.8 * t[:, None] + phase + np.arange(7) * 0.4)
    fing = 0.04 / (1.0 + np.exp(4.0 * (t - close_at)))
    return q, fing


def frame_image(k: int, size: tuple[int, int], seed: int) -> np.ndarray:
    h, w = size
    y, x = np.mgrid[0:h, 0:w]
    img = np.empty((h, w, 3), np.uint8)
    img[..., 0] = (90 + 100 * x / max(w - 1, 1)).astype(np.uint8)
    img[..., 1] = (90 + 100 * y / max(h - 1, 1)).astype(np.uint8)
    img[..., 2] = np.uint8((60 + 7 * k + 40 * seed) % 200 + 40)
    cx = int((0.2 + 0.6 * ((k * 0.01) % 1.0)) * w)
    img[h // 3: h // 3 + h // 6, max(cx - w // 12, 0): cx + w // 12] = (230, 40, 40)
    return img


def jpeg(img: np.ndarray, quality: int = 85) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(img).save(buf, format="JPEG", quality=quality)
    return buf.getvalue()


class _Bag:
    def __init__(self, writer, ts):
        self.writer, self.ts, self.conns = writer, ts, {}

    def put(self, topic: str, msgtype: str, msg, ns: int) -> None:
        conn = self.conns.get(topic)
        if conn is None:
            conn = self.conns[topic] = self.writer.add_connection(topic, msgtype, typestore=self.ts)
        self.writer.write(conn, ns, bytes(self.ts.serialize_cdr(msg, msgtype)))


def _joint_msgs(bag: _Bag, spec: BagSpec, t0: int, ep: int) -> None:
    ts = bag.ts
    JointState = ts.types["sensor_msgs/msg/JointState"]
    Multi = ts.types["std_msgs/msg/Float64MultiArray"]
    Layout = ts.types["std_msgs/msg/MultiArrayLayout"]
    Pose, PoseStamped = ts.types["geometry_msgs/msg/Pose"], ts.types["geometry_msgs/msg/PoseStamped"]
    Point, Quat = ts.types["geometry_msgs/msg/Point"], ts.types["geometry_msgs/msg/Quaternion"]
    n = int(spec.seconds * spec.joint_hz) + 1
    t = np.arange(n) / spec.joint_hz
    phase, mid, scale = 0.7 * ep + 0.3 * spec.seed, spec.seconds / 2, motion_scale(spec.seed, ep)
    q, fing = joint_motion(t, phase, mid, scale)
    qn, fn = joint_motion(t + 1.0 / spec.joint_hz, phase, mid, scale)
    for k in range(n):
        if "stops_early" in spec.faults and t[k] > 0.6 * spec.seconds:
            break
        if "gap" in spec.faults and 0.4 * spec.seconds < t[k] < 0.4 * spec.seconds + 0.6:
            continue
        ns = t0 + round(t[k] * 1e9)
        stamp = ns  # the sensor's clock (header); ns is the recorder's receive time
        if "non_monotonic" in spec.faults and k == n // 2:
            stamp -= 300_000_000
        pos = np.concatenate([q[k], [fing[k], fing[k]]])
        bag.put("/joint_states", "sensor_msgs/msg/JointState",
                JointState(header=_header(ts, stamp), name=list(ARM_JOINTS + FINGERS),
                           position=pos, velocity=np.zeros(9), effort=np.zeros(9)), ns)
        cmd = np.concatenate([qn[k], [1.0 if fn[k] > 0.02 else 0.0]])
        bag.put("/joint_command", "std_msgs/msg/Float64MultiArray",
                Multi(layout=Layout(dim=[], data_offset=0), data=cmd), ns)
        yaw = 0.3 * np.sin(0.8 * t[k] + ep)
        pose = Pose(position=Point(x=0.4 + 0.1 * np.sin(t[k]), y=0.1 * np.cos(t[k]), z=0.3),
                    orientation=Quat(x=1.0 * np.cos(yaw / 2), y=1.0 * np.sin(yaw / 2), z=0.0,
                                     w=0.0))
        bag.put("/eef_pose", "geometry_msgs/msg/PoseStamped",
                PoseStamped(header=_header(ts, ns), pose=pose), ns)
        if spec.tf:
            _tf_msg(bag, ns, pose)


def _tf_msg(bag: _Bag, ns: int, pose) -> None:
    """/tf with two transforms: a fixed world -> panda_link0 and panda_link0 -> panda_hand."""
    ts = bag.ts
    T = ts.types
    Vec, Quat = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"]
    Tr, TrS = T["geometry_msgs/msg/Transform"], T["geometry_msgs/msg/TransformStamped"]
    base = TrS(header=_header(ts, ns, "world"), child_frame_id="panda_link0",
               transform=Tr(translation=Vec(x=0.0, y=0.0, z=0.8),
                            rotation=Quat(x=0.0, y=0.0, z=0.0, w=1.0)))
    p, o = pose.position, pose.orientation
    hand = TrS(header=_header(ts, ns, "panda_link0"), child_frame_id="panda_hand",
               transform=Tr(translation=Vec(x=p.x, y=p.y, z=p.z),
                            rotation=Quat(x=o.x, y=o.y, z=o.z, w=o.w)))
    bag.put("/tf", "tf2_msgs/msg/TFMessage", T["tf2_msgs/msg/TFMessage"](transforms=[base, hand]), ns)


def _camera_msgs(bag: _Bag, spec: BagSpec, t0: int) -> None:
    ts = bag.ts
    n = int(spec.seconds * spec.camera_hz) + 1
    for k in range(n):
        ns = t0 + round(k / spec.camera_hz * 1e9)
        size = spec.image_size
        if "image_resize" in spec.faults and k > n // 2:
            size = (size[0] // 2, size[1] // 2)
        img = frame_image(k, size, spec.seed)
        if spec.compressed:
            msg = ts.types["sensor_msgs/msg/CompressedImage"](
                header=_header(ts, ns, "camera"), format="jpeg",
                data=np.frombuffer(jpeg(img), np.uint8))
            bag.put("/camera/image_raw/compressed", "sensor_msgs/msg/CompressedImage", msg, ns)
        else:
            msg = ts.types["sensor_msgs/msg/Image"](
                header=_header(ts, ns, "camera"), height=size[0], width=size[1],
                encoding="rgb8", is_bigendian=0, step=size[1] * 3, data=img.reshape(-1))
            bag.put("/camera/image_raw", "sensor_msgs/msg/Image", msg, ns)


def write_bag(path: str | Path, spec: BagSpec | None = None) -> Path:
    """Write one rosbag2 directory (``metadata.yaml`` + ``.mcap``) at ``path``."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    spec = spec or BagSpec()
    ts = _typestore()
    String = ts.types["std_msgs/msg/String"]
    with Writer(Path(path), version=8, storage_plugin=StoragePlugin.MCAP) as writer:
        bag = _Bag(writer, ts)
        for key, value in spec.metadata.items():
            writer.set_custom_data(key, value)
        for ep in range(spec.episodes):
            t0 = T0_NS + int(ep * (spec.seconds + spec.pause_s) * 1e9)
            if spec.episodes > 1:
                bag.put("/episode", "std_msgs/msg/String", String(data=spec.task or ""), t0)
            if spec.task is not None:
                bag.put("/task", "std_msgs/msg/String", String(data=spec.task), t0)
            _joint_msgs(bag, spec, t0, ep)
            if spec.camera:
                _camera_msgs(bag, spec, t0)
    return Path(path)


def topic_map(camera: bool = True, compressed: bool = True) -> dict:
    """The ``mcap:`` block that maps these bags (state 7 joints + 1 finger + EEF pose;
    action 7 joint targets + gripper target)."""
    block: dict = {
        "fps": 30,
        "state": [{"topic": "/joint_states", "names": list(ARM_JOINTS)},
                  {"topic": "/joint_states", "names": [FINGERS[0]]},
                  {"topic": "/eef_pose"}],
        "action": [{"topic": "/joint_command", "width": 8}],
        "task_topic": "/task",
    }
    if camera:
        block["cameras"] = {"wrist": "/camera/image_raw/compressed" if compressed
                            else "/camera/image_raw"}
    return block


def field_map() -> dict:
    """A field map for :func:`topic_map`'s layout (state 15, action 8)."""
    return {"description": "Panda in ROS 2: joints, finger, EEF pose; joint targets",
            "slices": [
                {"name": "arm", "kind": "joint", "state": {"start": 0, "stop": 7, "tag": "abs_joint"},
                 "action": {"start": 0, "stop": 7, "tag": "abs_joint"}},
                {"name": "gripper", "kind": "gripper", "gripper_open": 0.04, "gripper_closed": 0.0,
                 "state": {"start": 7, "stop": 8, "tag": "abs_joint"}},
                {"name": "gripper_cmd", "kind": "gripper", "gripper_open": 1.0,
                 "gripper_closed": 0.0, "action": {"start": 7, "stop": 8, "tag": "abs_joint"}},
                {"name": "eef", "kind": "eef", "state": {"start": 8, "stop": 15, "tag": "abs_quat"}},
            ]}
