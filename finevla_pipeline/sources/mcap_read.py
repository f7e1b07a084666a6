"""Read ROS 2 bags in MCAP storage with ``mcap`` + ``mcap-ros2-support`` (no ROS install).

Messages are decoded from the schemas embedded in the file (``ros2msg`` / ``ros2idl``, CDR).
A bag is one ``.mcap`` file or a rosbag2 directory (``metadata.yaml`` + its ``.mcap`` files).
When a file has no summary section (a recorder that was killed), it is read by a linear scan;
a file that ends mid-record raises :class:`TruncatedBag` naming the file, the byte offset and
how many messages were read before it.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

SUPPORTED_ENCODINGS = ("cdr",)


class McapSourceError(RuntimeError):
    """An MCAP input that cannot be used; the message names the file and topic."""


class TruncatedBag(McapSourceError):
    """The file ends mid-record (no footer, no summary): a recording that was cut off."""

    def __init__(self, path: Path, offset: int, messages: int, err: Exception):
        self.path, self.offset, self.messages = path, offset, messages
        after = f" after {messages} messages" if messages >= 0 else ""
        super().__init__(f"{path}: truncated MCAP file (no summary section; the linear scan "
                         f"stops at byte {offset} of {path.stat().st_size}{after}: "
                         f"{type(err).__name__}: {err})")


@dataclass
class TopicInfo:
    topic: str
    type: str
    encoding: str
    schema_encoding: str
    count: int = 0
    first_ns: int | None = None
    last_ns: int | None = None

    @property
    def rate_hz(self) -> float | None:
        if self.count < 2 or self.first_ns is None or self.last_ns in (None, self.first_ns):
            return None
        return (self.count - 1) / ((self.last_ns - self.first_ns) * 1e-9)


@dataclass
class BagInfo:
    """What a full decode of a bag found (log times, in ns since the epoch)."""

    path: Path
    files: list[Path]
    topics: dict[str, TopicInfo] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    has_summary: bool = True
    decoded: int = 0

    @property
    def message_count(self) -> int:
        return sum(t.count for t in self.topics.values())

    @property
    def start_ns(self) -> int | None:
        firsts = [t.first_ns for t in self.topics.values() if t.first_ns is not None]
        return min(firsts) if firsts else None

    @property
    def end_ns(self) -> int | None:
        lasts = [t.last_ns for t in self.topics.values() if t.last_ns is not None]
        return max(lasts) if lasts else None


def ros_type(name: str) -> str:
    """``sensor_msgs/msg/JointState`` -> ``sensor_msgs/JointState``."""
    return name.replace("/msg/", "/")


def is_bag_dir(path: Path) -> bool:
    return path.is_dir() and (path / "metadata.yaml").is_file()


def bag_files(bag: Path) -> list[Path]:
    """The ``.mcap`` files of one bag (a file, or a rosbag2 directory in its listed order)."""
    if bag.is_file():
        return [bag]
    meta = rosbag2_metadata(bag)
    rel = meta.get("relative_file_paths") or []
    files = [bag / r for r in rel] if rel else sorted(bag.glob("*.mcap"))
    missing = [f for f in files if not f.is_file()]
    if missing:
        raise McapSourceError(f"{bag / 'metadata.yaml'}: lists {missing[0].name}, which is "
                              "not in the bag directory")
    if not files:
        raise McapSourceError(f"{bag}: no .mcap files in the bag directory")
    return files


def rosbag2_metadata(bag: Path) -> dict[str, Any]:
    path = bag / "metadata.yaml"
    if not path.is_file():
        return {}
    try:
        raw = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as err:
        raise McapSourceError(f"{path}: not valid YAML: {err}") from None
    return dict(raw.get("rosbag2_bagfile_information") or {})


def list_bags(path: Path) -> list[Path]:
    """Every bag under ``path``: the file itself, the rosbag2 directory itself, or the
    ``.mcap`` files and rosbag2 directories directly inside it (sorted by name)."""
    path = Path(path)
    if path.is_file() or is_bag_dir(path):
        return [path]
    if not path.is_dir():
        raise McapSourceError(f"{path}: not found")
    bags = sorted(p for p in path.iterdir() if (p.is_file() and p.suffix == ".mcap")
                  or is_bag_dir(p))
    if not bags:
        raise McapSourceError(f"{path}: no .mcap files or rosbag2 directories found")
    return bags


class _Decoders:
    """One CDR decoder per channel, built from the schema embedded in the file."""

    def __init__(self, path: Path):
        from mcap_ros2.decoder import DecoderFactory

        self.path, self.factory, self.cache = path, DecoderFactory(), {}

    def __call__(self, schema, channel, data: bytes):
        dec = self.cache.get(channel.id)
        if dec is None:
            if channel.message_encoding not in SUPPORTED_ENCODINGS:
                raise McapSourceError(
                    f"{self.path}: topic {channel.topic}: message encoding "
                    f"{channel.message_encoding!r} is not supported (expected "
                    f"{', '.join(SUPPORTED_ENCODINGS)})")
            try:
                dec = self.factory.decoder_for(channel.message_encoding, schema)
            except Exception as err:  # noqa: BLE001 - the decoder library's own errors
                raise McapSourceError(f"{self.path}: topic {channel.topic}: cannot build a "
                                      f"decoder from the embedded schema: {err}") from None
            if dec is None:
                raise McapSourceError(f"{self.path}: topic {channel.topic}: no schema to "
                                      f"decode {channel.message_encoding!r} messages")
            self.cache[channel.id] = dec
        return dec(data)


def _summary(reader):
    try:
        return reader.get_summary()
    except Exception:  # noqa: BLE001 - a missing or cut-off footer
        return None


def iter_raw(path: Path, topics: Iterable[str] | None = None, log_time_order: bool = False
             ) -> Iterator[tuple[Any, Any, Any]]:
    """``(schema, channel, message)`` of one file, in file order (the order rosbag2 wrote
    them; a third faster than mcap's log-time heap) or ``log_time_order``. A file without a
    summary is scanned linearly; :class:`TruncatedBag` when the scan hits a cut-off record."""
    from mcap.reader import NonSeekingReader, make_reader

    wanted = None if topics is None else set(topics)
    with open(path, "rb") as f:
        reader = make_reader(f)
        if _summary(reader) is not None:
            yield from reader.iter_messages(topics=wanted, log_time_order=log_time_order)
            return
        f.seek(0)
        n = 0
        try:
            for item in NonSeekingReader(f).iter_messages(topics=wanted, log_time_order=False):
                n += 1
                yield item
        except Exception as err:  # noqa: BLE001 - EndOfFile, struct errors, CRC errors
            raise TruncatedBag(path, f.tell(), n, err) from None


def iter_decoded(bag: Path, topics: Iterable[str] | None = None
                 ) -> Iterator[tuple[Any, Any, Any]]:
    """``(channel, message, decoded)`` for every message of every file of ``bag``."""
    topics = None if topics is None else list(topics)
    for path in bag_files(bag):
        decode = _Decoders(path)
        for schema, channel, message in iter_raw(path, topics):
            yield channel, message, decode(schema, channel, message.data)


def channels_and_metadata(path: Path) -> tuple[list[tuple[Any, Any]], dict, bool]:
    """``[(channel, schema)]``, the metadata records and whether the file has a summary."""
    from mcap.reader import make_reader
    from mcap.records import Channel, Metadata, Schema
    from mcap.stream_reader import StreamReader

    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = _summary(reader)
        if summary is not None:
            chans = [(c, summary.schemas.get(c.schema_id)) for c in summary.channels.values()]
            meta = _metadata(reader)
            return chans, meta, True
        f.seek(0)
        chans, meta = {}, {}
        schemas: dict = {}
        try:
            for rec in StreamReader(f).records:
                if isinstance(rec, Schema):
                    schemas[rec.id] = rec
                elif isinstance(rec, Channel):
                    chans[rec.id] = (rec, schemas.get(rec.schema_id))
                elif isinstance(rec, Metadata):
                    meta[rec.name] = dict(rec.metadata)
        except Exception as err:  # noqa: BLE001 - EndOfFile, struct or CRC errors: cut off
            raise TruncatedBag(path, f.tell(), -1, err) from None
        return list(chans.values()), meta, False


def _metadata(reader) -> dict[str, dict[str, str]]:
    try:
        return {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    except Exception:  # noqa: BLE001 - a file without a metadata index
        return {}


def bag_info(bag: Path, decode: bool = True) -> BagInfo:
    """Topics, types, counts and log-time ranges of ``bag``, from decoding every message
    (``decode=False`` only reads the records). Raises :class:`TruncatedBag` if cut off."""
    bag = Path(bag)
    info = BagInfo(path=bag, files=bag_files(bag))
    for path in info.files:
        chans, meta, has_summary = channels_and_metadata(path)
        info.has_summary &= has_summary
        info.metadata.update(meta)
        for ch, schema in chans:
            info.topics.setdefault(ch.topic, TopicInfo(
                ch.topic, schema.name if schema else "?", ch.message_encoding,
                schema.encoding if schema else ""))
        decoder = _Decoders(path)
        for schema, channel, message in iter_raw(path):
            t = info.topics[channel.topic]
            if decode:
                decoder(schema, channel, message.data)
                info.decoded += 1
            t.count += 1
            t.first_ns = message.log_time if t.first_ns is None else min(t.first_ns,
                                                                          message.log_time)
            t.last_ns = message.log_time if t.last_ns is None else max(t.last_ns,
                                                                        message.log_time)
    return info


def bag_metadata_value(bag: Path, key: str, records: dict[str, dict[str, str]]) -> str | None:
    """``key`` from the MCAP metadata records, else the rosbag2 ``custom_data``."""
    for rec in records.values():
        if key in rec:
            return str(rec[key])
    if is_bag_dir(bag):
        custom = rosbag2_metadata(bag).get("custom_data") or {}
        if isinstance(custom, dict) and key in custom:
            return str(custom[key])
    return None
