"""``format: mcap``: the reader on bags written by rosbag2 itself, cross-checked with rosbags;
the converter on robot-shaped bags written by rosbags' real rosbag2 writer (ROS 2 Humble
message definitions), and every bad input of issue 11."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import polars as pl
import pytest
import yaml

from finevla_pipeline.config import McapSpec
from finevla_pipeline.sources.mcap import prepare_mcap
from finevla_pipeline.sources.mcap_read import McapSourceError, bag_info, iter_decoded
from finevla_pipeline.sources.robot_bags import (
    ARM_JOINTS,
    BagSpec,
    joint_motion,
    motion_scale,
    topic_map,
    write_bag,
)
from finevla_pipeline.sources.writer import ConversionError, read_conversion

REAL = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "real" / "ros2_mcap"


def _real(name: str) -> Path:
    bag = REAL / name
    if not (bag / "metadata.yaml").is_file():
        pytest.skip(f"real ROS 2 bags not found at {REAL} (needs ../shared/data/real)")
    return bag


def _spec(**over) -> McapSpec:
    return McapSpec.model_validate({**topic_map(), **over})


# -- the real bags ----------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["talker", "cdr_test"])
def test_real_bag_topics_counts_and_times_match_rosbag2s_metadata(name):
    bag = _real(name)
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    info = bag_info(bag)
    assert info.decoded == info.message_count == meta["message_count"]
    want = {t["topic_metadata"]["name"]: (t["topic_metadata"]["type"], t["message_count"])
            for t in meta["topics_with_message_count"]}
    assert {t: (ti.type, ti.count) for t, ti in info.topics.items()} == want
    start = meta["starting_time"]["nanoseconds_since_epoch"]
    assert info.start_ns == start
    assert info.end_ns - info.start_ns == meta["duration"]["nanoseconds"]
    assert all(ti.encoding == "cdr" for ti in info.topics.values())


# The two ways the readers differ, both representation only: rosbags gives an empty struct
# the CDR padding member ROS 2 inserts, and reads ``byte`` (an octet in ROS 2) as int8.
DUMMY = "structure_needs_at_least_one_member"


def _octets(name: str, value):
    if name.startswith("byte_") and isinstance(value, list):
        return [v % 256 for v in value]
    return value % 256 if name.startswith("byte_") and isinstance(value, int) else value


def _plain(obj):
    """A decoded message as plain Python (both readers' message classes -> dicts/lists)."""
    if isinstance(obj, bytes | bytearray | memoryview):
        return list(bytes(obj))
    if isinstance(obj, np.ndarray):
        return [_plain(x) for x in obj.tolist()]
    if isinstance(obj, list | tuple):
        return [_plain(x) for x in obj]
    if isinstance(obj, np.generic):
        return obj.item()
    if dataclasses.is_dataclass(obj):  # rosbags; ROS 2 constants are UPPERCASE, fields not
        return {f.name: _octets(f.name, _plain(getattr(obj, f.name)))
                for f in dataclasses.fields(obj)
                if f.name not in ("__msgtype__", DUMMY) and not f.name.isupper()}
    slots = getattr(type(obj), "__slots__", None)  # mcap-ros2's message classes
    if slots is not None:
        return {k: _plain(getattr(obj, k)) for k in slots}
    return obj


@pytest.mark.parametrize("name", ["talker", "cdr_test"])
def test_every_message_decodes_as_rosbags_decodes_it(name):
    """Each message's bytes, decoded by mcap-ros2 (ours) and by rosbags' CDR deserializer with
    the types the bag itself defines, give the same fields."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    from finevla_pipeline.sources.mcap_read import bag_files, iter_raw

    bag = _real(name)
    ours = [(ch.topic, m.log_time, _plain(msg)) for ch, m, msg in iter_decoded(bag)]
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        theirs = [(ch.topic, m.log_time, _plain(reader.deserialize(m.data, types[ch.topic])))
                  for path in bag_files(bag) for _s, ch, m in iter_raw(path)]
    assert len(ours) == len(theirs) == bag_info(bag).message_count
    assert ours == theirs


def test_rosbags_reader_yields_the_same_messages_for_cdr_test():
    """rosbags' own reader (its MCAP storage) on the same bag: same topics, stamps and bytes.
    (On talker.mcap, written by the Go MCAP library, rosbags 0.11.9 yields no messages at all:
    it infers per-channel counts from message-index offsets; ours reads all 20.)"""
    from rosbags.rosbag2 import Reader

    from finevla_pipeline.sources.mcap_read import bag_files, iter_raw

    bag = _real("cdr_test")
    ours = sorted((ch.topic, m.log_time, bytes(m.data))
                  for path in bag_files(bag) for _s, ch, m in iter_raw(path))
    with Reader(bag) as reader:
        theirs = sorted((c.topic, t, bytes(raw)) for c, t, raw in reader.messages())
    assert ours == theirs and len(ours) == 7


# -- robot bags -> LeRobot ------------------------------------------------------------------


def _convert(tmp_path: Path, bags: Path, spec: McapSpec | None = None) -> Path:
    return prepare_mcap(bags, spec or _spec(), tmp_path / "out", "finevla/test_mcap")


def test_robot_bags_become_a_lerobot_dataset_with_zero_order_held_state(tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from finevla_pipeline.sources.lerobot import build_index, open_dataset

    for ep in range(2):
        write_bag(tmp_path / "bags" / f"ep{ep}", BagSpec(seconds=2.0, seed=ep))
    out = _convert(tmp_path, tmp_path / "bags")
    ds = LeRobotDataset("finevla/test_mcap", root=out)
    assert ds.num_episodes == 2 and ds.fps == 30
    assert ds.meta.features["observation.state"]["names"][:7] == list(ARM_JOINTS)
    index = build_index(out, "m")
    assert index["length"].to_list() == [61, 61] and set(index["video_status"]) == {"ok"}
    assert set(index["task"]) == {"pick up the red block"}
    vec = open_dataset(out).vectors(1)
    grid = np.arange(61) / 30.0
    held = np.floor(grid * 100.0 + 1e-6) / 100.0  # latest 100 Hz joint message at/before t
    q, fing = joint_motion(held, phase=0.3, close_at=1.0, scale=motion_scale(1, 0))
    np.testing.assert_allclose(vec["observation.state"][:, :7], q, atol=1e-5)
    np.testing.assert_allclose(vec["observation.state"][:, 7], fing, atol=1e-5)
    frame = ds[int(ds.meta.episodes[0]["dataset_from_index"]) + 10]
    assert tuple(frame["observation.images.wrist"].shape) == (3, 96, 128)
    conv = read_conversion(out)
    assert conv["kept"].all() and conv["origin"].to_list() == ["ep0", "ep1"]


def test_unchanged_bags_are_not_converted_again(tmp_path):
    write_bag(tmp_path / "bags" / "ep0", BagSpec(seconds=1.0, camera=False))
    spec = _spec(cameras={})
    out = _convert(tmp_path, tmp_path / "bags", spec)
    stamp = (out / "meta" / "info.json").stat().st_mtime_ns
    assert _convert(tmp_path, tmp_path / "bags", spec) == out
    assert (out / "meta" / "info.json").stat().st_mtime_ns == stamp
    _convert(tmp_path, tmp_path / "bags", _spec(cameras={}, fps=15))  # new settings: redone
    assert json.loads((out / "meta" / "info.json").read_text())["fps"] == 15


@pytest.mark.parametrize("split", ["marker", "gap"])
def test_one_bag_splits_into_episodes(tmp_path, split):
    from finevla_pipeline.sources.lerobot import build_index

    write_bag(tmp_path / "bags" / "long", BagSpec(seconds=1.5, episodes=3, camera=False))
    spec = _spec(cameras={}, split=split, marker_topic="/episode", gap_s=0.5)
    out = _convert(tmp_path, tmp_path / "bags", spec)
    index = build_index(out, "m")
    assert index.height == 3 and index["length"].to_list() == [46, 46, 46]
    assert read_conversion(out)["origin"].to_list() == ["long#0", "long#1", "long#2"]


def test_raw_images_and_the_next_state_action(tmp_path):
    from finevla_pipeline.sources.lerobot import open_dataset

    write_bag(tmp_path / "bags" / "raw", BagSpec(seconds=1.0, compressed=False))
    spec = _spec(action=[], cameras={"cam": "/camera/image_raw"})
    out = _convert(tmp_path, tmp_path / "bags", spec)
    vec = open_dataset(out).vectors(0)
    np.testing.assert_allclose(vec["action"][:-1], vec["observation.state"][1:])
    info = json.loads((out / "meta" / "info.json").read_text())
    assert info["features"]["observation.images.cam"]["shape"] == [96, 128, 3]


def test_a_tf_frame_pair_gives_the_same_pose_as_the_pose_topic(tmp_path):
    from finevla_pipeline.sources.lerobot import open_dataset

    write_bag(tmp_path / "bags" / "tf", BagSpec(seconds=1.0, camera=False, tf=True))
    spec = _spec(cameras={}, state=[{"topic": "/eef_pose"},
                                    {"topic": "/tf", "parent": "panda_link0", "frame": "panda_hand"}])
    out = _convert(tmp_path, tmp_path / "bags", spec)
    state = open_dataset(out).vectors(0)["observation.state"]
    assert state.shape == (31, 14)
    np.testing.assert_allclose(state[:, 7:], state[:, :7], atol=1e-6)
    names = json.loads((out / "meta" / "info.json").read_text())["features"][
        "observation.state"]["names"]
    assert names[:3] == ["eef_pose.x", "eef_pose.y", "eef_pose.z"] and names[7] == "tf.x"


# -- bad input ------------------------------------------------------------------------------


@pytest.mark.parametrize("fault,code", [
    ("non_monotonic", "non_monotonic_stamps"), ("gap", "stamp_gap"),
    ("stops_early", "topic_stopped_early"), ("image_resize", "image_size_changed")])
def test_bad_episodes_are_rejected_with_their_reason(tmp_path, fault, code):
    write_bag(tmp_path / "bags" / "a_good", BagSpec(seconds=2.0))
    write_bag(tmp_path / "bags" / "b_bad", BagSpec(seconds=2.0, faults=(fault,)))
    conv = read_conversion(_convert(tmp_path, tmp_path / "bags"))
    assert conv["kept"].to_list() == [True, False]
    bad = conv.row(1, named=True)
    assert bad["origin"] == "b_bad" and bad["reason_code"] == code, bad["reason"]
    assert ("/joint_states" in bad["reason"]) or ("camera wrist" in bad["reason"])


def test_a_topic_the_bag_lacks_is_named(tmp_path):
    write_bag(tmp_path / "bags" / "a", BagSpec(seconds=1.0))
    write_bag(tmp_path / "bags" / "b", BagSpec(seconds=1.0, camera=False))
    conv = read_conversion(_convert(tmp_path, tmp_path / "bags"))
    row = conv.filter(~pl.col("kept")).row(0, named=True)
    assert row["origin"] == "b" and row["reason_code"] == "topic_missing"
    assert "/camera/image_raw/compressed" in row["reason"] and "/joint_states" in row["reason"]


def _rewrite(src: Path, dst: Path, encoding: str | None = None, summary: bool = True) -> Path:
    """Copy every record of ``src`` into a new MCAP file with mcap's own writer, optionally
    without a summary section or with another message encoding on /joint_states."""
    from mcap.reader import make_reader
    from mcap.writer import IndexType, Writer

    with open(src, "rb") as f, open(dst, "wb") as out:
        reader = make_reader(f)
        kw = {} if summary else {"index_types": IndexType.NONE, "repeat_channels": False,
                                 "repeat_schemas": False, "use_statistics": False,
                                 "use_summary_offsets": False}
        w = Writer(out, **kw)
        w.start(profile="ros2", library="test")
        ids: dict[int, int] = {}
        summ = reader.get_summary()
        for cid, ch in summ.channels.items():
            sc = summ.schemas[ch.schema_id]
            sid = w.register_schema(sc.name, sc.encoding, sc.data)
            enc = encoding if (encoding and ch.topic == "/joint_states") else ch.message_encoding
            ids[cid] = w.register_channel(ch.topic, enc, sid)
        for _schema, ch, m in reader.iter_messages():
            w.add_message(ids[ch.id], m.log_time, m.data, m.publish_time)
        w.finish()
    return dst


def _mcap_of(bag_dir: Path) -> Path:
    return next(bag_dir.glob("*.mcap"))


def test_no_summary_section_falls_back_to_a_linear_scan(tmp_path):
    from finevla_pipeline.sources.lerobot import open_dataset

    bag = write_bag(tmp_path / "src", BagSpec(seconds=1.0, camera=False))
    (tmp_path / "bags").mkdir()
    plain = _rewrite(_mcap_of(bag), tmp_path / "bags" / "plain.mcap", summary=False)
    info = bag_info(plain)
    assert not info.has_summary and info.topics["/joint_states"].count == 101
    out = _convert(tmp_path, tmp_path / "bags", _spec(cameras={}))
    assert len(open_dataset(out).vectors(0)["observation.state"]) == 31


def test_a_truncated_bag_is_rejected_naming_the_file(tmp_path):
    bag = write_bag(tmp_path / "src", BagSpec(seconds=1.0, camera=False))
    (tmp_path / "bags").mkdir()
    write_bag(tmp_path / "bags" / "a_good", BagSpec(seconds=1.0, camera=False))
    data = _rewrite(_mcap_of(bag), tmp_path / "plain.mcap", summary=False).read_bytes()
    cut = tmp_path / "bags" / "b_cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.7)])
    conv = read_conversion(_convert(tmp_path, tmp_path / "bags", _spec(cameras={})))
    row = conv.filter(~pl.col("kept")).row(0, named=True)
    assert row["reason_code"] == "truncated_bag" and str(cut) in row["reason"]


def test_an_unknown_message_encoding_fails_naming_file_and_topic(tmp_path):
    bag = write_bag(tmp_path / "src", BagSpec(seconds=1.0, camera=False))
    (tmp_path / "bags").mkdir()
    bad = _rewrite(_mcap_of(bag), tmp_path / "bags" / "json.mcap", encoding="json")
    with pytest.raises(McapSourceError, match=r"json\.mcap.*/joint_states.*'json'"):
        _convert(tmp_path, tmp_path / "bags", _spec(cameras={}))
    assert bad.is_file()


def test_a_failed_conversion_keeps_the_previous_good_dataset(tmp_path):
    write_bag(tmp_path / "bags" / "a", BagSpec(seconds=1.0, camera=False))
    out = _convert(tmp_path, tmp_path / "bags", _spec(cameras={}))
    before = (out / "meta" / "info.json").read_text()
    shutil.rmtree(tmp_path / "bags" / "a")
    write_bag(tmp_path / "bags" / "a", BagSpec(seconds=1.0, camera=False, faults=("gap",)))
    with pytest.raises(ConversionError, match="stamp_gap"):
        _convert(tmp_path, tmp_path / "bags", _spec(cameras={}))
    assert (out / "meta" / "info.json").read_text() == before
    assert read_conversion(out)["kept"].all()


def test_config_rejects_a_marker_split_without_a_marker_topic():
    with pytest.raises(ValueError, match="marker_topic"):
        _spec(split="marker")
