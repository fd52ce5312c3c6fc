"""Small reader/writer for ROS 2 MCAP bags on top of `mcap` and `mcap-ros2-support`.

`rosbag2` is not available as a wheel, so the project's tools (mfpm_make_bag, mfpm_replay,
mfpm_play, mfpm_record, the demo) read and write bags through this module only.

Files are written the way `ros2 bag record -s mcap` (rosbag2_storage_mcap, Jazzy) writes them:
profile `ros2`, one Schema per type named `pkg/msg/Type` with encoding `ros2msg` (the .msg text
with its dependencies appended), one Channel per topic with message encoding `cdr` and the
channel metadata `offered_qos_profiles` (YAML, Jazzy's string enums) and `topic_type_hash`
(when known), zstd-compressed chunks with CRCs, and a full summary section.

    with BagWriter("out.mcap") as bag:
        bag.write("/keypoints", msg, log_time_ns, "std_msgs/msg/Float32MultiArray")

    bag = open_bag("in.mcap")            # reads the summary only: milliseconds for any size
    bag.require_topics(["/keypoints"])   # BagError listing the topics that are there
    for m in bag.messages(["/keypoints"]):   # chunk CRCs checked as the data is read
        m.topic, m.type_name, m.log_time_ns, m.msg, m.raw

Every failure to read a file is one `BagError` whose message names the file and the problem:
a missing, empty, cut or foreign file at `open_bag`, a corrupt chunk when it is read.
"""
from __future__ import annotations

import importlib
import io
import os
import struct
import zlib
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

from mcap.exceptions import McapError

from mfpm_ros.files import input_file_problem
from mcap.reader import make_reader
from mcap.opcode import Opcode
from mcap.data_stream import ReadDataStream
from mcap.records import Channel, Footer, Header, Message, Schema, Statistics
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer as McapWriter

MCAP_MAGIC = b"\x89MCAP0\r\n"
PROFILE = "ros2"
SCHEMA_ENCODING = "ros2msg"
MESSAGE_ENCODING = "cdr"
# rosbag2_storage_mcap's default chunk size (mcap::McapWriterOptions::chunkSize).
CHUNK_SIZE = 768 * 1024
LIBRARY = "mfpm_ros.bags.mcap_io"

# rmw's "infinite" duration as rosbag2 writes it (RMW_DURATION_INFINITE).
_INFINITE = "{sec: 9223372036, nsec: 854775807}"


class BagError(Exception):
    """The one error for an unusable bag: missing, empty, not MCAP, truncated, corrupt, or a
    requested topic that the file does not hold. The message names the file and the problem."""

    def __init__(self, path: str | os.PathLike, problem: str) -> None:
        self.path = str(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")


# --------------------------------------------------------------------------- type names

def normalize_type_name(type_name: str) -> str:
    """'std_msgs/Float32MultiArray' or 'std_msgs/msg/Float32MultiArray' -> the latter, the form
    rosbag2 stores as the schema name and rclpy reports in the graph."""
    parts = type_name.strip().split("/")
    if len(parts) == 2 and all(parts):
        return f"{parts[0]}/msg/{parts[1]}"
    if len(parts) == 3 and parts[1] == "msg" and parts[0] and parts[2]:
        return type_name.strip()
    raise ValueError(f"'{type_name}' is not a ROS 2 message type name (pkg/msg/Type)")


def message_class(type_name: str) -> type | None:
    """The generated rclpy message class for `type_name`, or None when its package is not
    installed (the third-party detector types here). Imports `pkg.msg` directly so that
    rosidl_runtime_py (not available as a wheel) is not needed."""
    pkg, _, name = normalize_type_name(type_name).split("/")
    try:
        module = importlib.import_module(f"{pkg}.msg")
    except ImportError:
        return None
    cls = getattr(module, name, None)
    return cls if isinstance(cls, type) else None


def _is_rclpy_message(obj: Any) -> bool:
    # Generated message classes get _TYPE_SUPPORT from their metaclass once imported.
    return hasattr(type(obj), "_TYPE_SUPPORT") and hasattr(type(obj), "get_fields_and_field_types")


def schema_text(type_name: str) -> str:
    """The full ros2msg schema text (the project's one source: msg_adapters.schemas)."""
    from msg_adapters.schemas import ros2msg_schema

    return ros2msg_schema(normalize_type_name(type_name))


def qos_yaml(*, reliable: bool = True, transient_local: bool = False, depth: int = 0,
             keep_all: bool = False) -> str:
    """One offered QoS profile as rosbag2 (Jazzy, metadata version 9) serialises it."""
    return (f"- history: {'keep_all' if keep_all else 'keep_last'}\n"
            f"  depth: {int(depth)}\n"
            f"  reliability: {'reliable' if reliable else 'best_effort'}\n"
            f"  durability: {'transient_local' if transient_local else 'volatile'}\n"
            f"  deadline: {_INFINITE}\n"
            f"  lifespan: {_INFINITE}\n"
            f"  liveliness: automatic\n"
            f"  liveliness_lease_duration: {_INFINITE}\n"
            f"  avoid_ros_namespace_conventions: false\n")


def qos_yaml_from_profiles(profiles: Iterable[Any]) -> str:
    """rclpy QoSProfile objects (e.g. from get_publishers_info_by_topic) -> rosbag2's YAML."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, ReliabilityPolicy

    text = ""
    for p in profiles:
        text += qos_yaml(reliable=p.reliability == ReliabilityPolicy.RELIABLE,
                         transient_local=p.durability == DurabilityPolicy.TRANSIENT_LOCAL,
                         depth=p.depth, keep_all=p.history == HistoryPolicy.KEEP_ALL)
    return text or "[]\n"


# --------------------------------------------------------------------------- writing

class BagWriter:
    """Writes a ROS 2 MCAP file. Output goes to a hidden temporary file next to `path` and is
    renamed onto `path` by `close()`, so a failure (or `abort()`) never leaves a partial bag
    behind. Use as a context manager: an exception inside the block aborts.

    Message objects are encoded with msg_adapters.cdr.serialize_message (rclpy's bytes with the
    alignment padding zeroed, where rclpy leaves it uninitialised), plain dicts of types without
    an installed package with mcap_ros2's schema-driven encoder (padding zeroed too): the same
    messages always give the same file, byte for byte.
    """

    def __init__(self, path: str | os.PathLike, *, compression: CompressionType = CompressionType.ZSTD,
                 chunk_size: int = CHUNK_SIZE) -> None:
        self.path = Path(path)
        if self.path.is_dir():
            raise BagError(self.path, "is a directory; give a .mcap file name")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.partial")
        self._stream = open(self._tmp, "wb")
        self._writer = McapWriter(self._stream, chunk_size=chunk_size, compression=compression)
        self._writer.start(profile=PROFILE, library=LIBRARY)
        self._schemas: dict[str, int] = {}      # type name -> schema id
        self._channels: dict[str, tuple[int, str]] = {}  # topic -> (channel id, type name)
        self._schema_texts: dict[str, str] = {}  # type name -> ros2msg text registered
        self._encoders: dict[str, Any] = {}     # type name -> mcap_ros2 encoder (dict/objects)
        self._sequence: dict[str, int] = {}
        self.message_count = 0
        self._open = True

    def add_topic(self, topic: str, type_name: str, *, schema: str | None = None,
                  offered_qos_profiles: str | None = None, type_hash: str = "") -> None:
        """Registers `topic` (done implicitly by `write`). `schema` overrides the project's
        schema source (the recorder passes none and lets it look the type up)."""
        type_name = normalize_type_name(type_name)
        if topic in self._channels:
            if self._channels[topic][1] != type_name:
                raise ValueError(f"topic {topic} already has type {self._channels[topic][1]}, "
                                 f"not {type_name}")
            return
        if type_name not in self._schemas:
            text = schema if schema is not None else schema_text(type_name)
            self._schemas[type_name] = self._writer.register_schema(
                type_name, SCHEMA_ENCODING, text.encode())
            self._schema_texts[type_name] = text
        metadata = {"offered_qos_profiles": offered_qos_profiles or qos_yaml(depth=10)}
        # rosbag2 always writes the key; an empty hash is what it stores when none is known.
        metadata["topic_type_hash"] = type_hash
        channel_id = self._writer.register_channel(
            topic=topic, message_encoding=MESSAGE_ENCODING,
            schema_id=self._schemas[type_name], metadata=metadata)
        self._channels[topic] = (channel_id, type_name)
        self._sequence[topic] = 0

    def topic_type(self, topic: str) -> str | None:
        entry = self._channels.get(topic)
        return entry[1] if entry else None

    def serialize(self, msg: Any, type_name: str) -> bytes:
        """CDR bytes, alignment padding zeroed, for a generated message object
        (msg_adapters.cdr), or for a dict / attribute object of a type without an installed
        package (mcap_ros2's encoder from the schema); bytes are taken as they are."""
        if isinstance(msg, (bytes, bytearray, memoryview)):
            return bytes(msg)
        if _is_rclpy_message(msg):
            from msg_adapters.cdr import serialize_message

            return serialize_message(msg)
        type_name = normalize_type_name(type_name)
        encoder = self._encoders.get(type_name)
        if encoder is None:
            from mcap_ros2._dynamic import serialize_dynamic

            text = self._schema_texts.get(type_name) or schema_text(type_name)
            encoder = serialize_dynamic(type_name, text)[type_name]
            self._encoders[type_name] = encoder
        return encoder(msg)

    def write(self, topic: str, msg_or_bytes: Any, log_time_ns: int, type_name: str | None = None,
              *, publish_time_ns: int | None = None) -> None:
        """Writes one message; `type_name` is needed the first time a topic is seen."""
        if not self._open:
            raise RuntimeError(f"{self.path}: writer is closed")
        if topic not in self._channels:
            if type_name is None:
                raise ValueError(f"first message on {topic} needs its type_name")
            self.add_topic(topic, type_name)
        channel_id, known_type = self._channels[topic]
        data = self.serialize(msg_or_bytes, known_type)
        sequence = self._sequence[topic]
        self._sequence[topic] = sequence + 1
        self._writer.add_message(channel_id=channel_id, log_time=int(log_time_ns), data=data,
                                 publish_time=int(log_time_ns if publish_time_ns is None
                                                  else publish_time_ns),
                                 sequence=sequence)
        self.message_count += 1

    def close(self) -> Path:
        """Writes the summary and moves the finished file onto `path`."""
        if not self._open:
            return self.path
        self._open = False
        try:
            self._writer.finish()
            self._stream.flush()
            os.fsync(self._stream.fileno())
            self._stream.close()
            os.replace(self._tmp, self.path)
        except BaseException:
            self._discard()
            raise
        return self.path

    def abort(self) -> None:
        """Drops everything written so far; `path` is left untouched."""
        if self._open:
            self._open = False
            self._discard()

    def _discard(self) -> None:
        try:
            self._stream.close()
        finally:
            self._tmp.unlink(missing_ok=True)

    def __enter__(self) -> "BagWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()

    def __del__(self) -> None:  # a writer dropped without close() leaves no temp file behind
        try:
            self.abort()
        except Exception:
            pass


# --------------------------------------------------------------------------- reading

@dataclass(frozen=True)
class TopicInfo:
    topic: str
    type_name: str
    message_count: int
    message_encoding: str
    schema_encoding: str


class BagMessage(NamedTuple):
    topic: str
    type_name: str
    log_time_ns: int
    msg: Any          # decoded message (see Bag.messages `decode`), None with decode=None
    raw: bytes        # the CDR bytes as stored in the file


class Bag:
    """An opened bag: its topics, counts and time range (from the summary); `messages` reads
    the data, checking each chunk's CRC as it goes."""

    def __init__(self, path: Path, header: Header, topics: dict[str, TopicInfo],
                 schemas: dict[str, str], start_ns: int, end_ns: int, message_count: int) -> None:
        self.path = path
        self.profile = header.profile
        self.library = header.library
        self.topics = topics
        self.schemas = schemas          # type name -> ros2msg text as stored
        self.start_ns, self.end_ns = start_ns, end_ns
        self.message_count = message_count

    def require_topics(self, topics: Iterable[str]) -> None:
        missing = [t for t in topics if t not in self.topics]
        if missing:
            present = ", ".join(f"{t} ({i.type_name})" for t, i in sorted(self.topics.items()))
            raise BagError(self.path, f"has no topic {', '.join(missing)}; "
                                      f"its topics are: {present or 'none'}")

    def count(self, topic: str) -> int:
        info = self.topics.get(topic)
        return info.message_count if info else 0

    def messages(self, topics: Iterable[str] | None = None, *, decode: str | None = "auto"
                 ) -> Iterator[BagMessage]:
        """Messages in log-time order (ties in file order).

        decode: 'auto' = the rclpy class when the type's package is installed (what a live
        subscriber gets), else mcap_ros2's decoded object; 'dynamic' = always mcap_ros2;
        'rclpy' = always rclpy (BagError if not installed); None = raw bytes only.
        """
        topics = None if topics is None else list(topics)
        if topics is not None:
            self.require_topics(topics)
        decoders: dict[int, Any] = {}
        try:
            stream = open(self.path, "rb")
        except OSError as error:
            raise BagError(self.path, f"cannot be opened ({error.strerror})") from None
        with stream:
            records = make_reader(stream, validate_crcs=True).iter_messages(
                topics=topics, log_time_order=True)
            while True:
                # The data is checked here, as it is read (open_bag read only the summary).
                try:
                    schema, channel, message = next(records)
                except StopIteration:
                    return
                except Exception as error:  # noqa: BLE001 - a cut/corrupt chunk is one BagError
                    raise BagError(self.path, f"is truncated or corrupt (unreadable data near "
                                              f"byte {_tell(stream)}: {_describe(error)})") from None
                type_name = schema.name if schema is not None else ""
                msg = None
                if decode is not None:
                    try:
                        decoder = decoders.get(channel.id)
                        if decoder is None:
                            decoder = decoders[channel.id] = self._decoder(schema, channel, decode)
                        msg = decoder(message.data)
                    except BagError:
                        raise
                    except (McapError, ValueError, struct.error, EOFError, KeyError) as error:
                        raise BagError(self.path, f"cannot be read: {_describe(error)}") from None
                yield BagMessage(channel.topic, type_name, message.log_time, msg, message.data)

    def _decoder(self, schema: Schema | None, channel: Channel, decode: str):
        if schema is None or channel.message_encoding != MESSAGE_ENCODING \
                or schema.encoding != SCHEMA_ENCODING:
            raise BagError(self.path, f"topic {channel.topic} is not a ROS 2 CDR channel "
                                      f"(encoding '{channel.message_encoding}')")
        cls = message_class(schema.name) if decode in ("auto", "rclpy") else None
        if cls is not None:
            from rclpy.serialization import deserialize_message

            return lambda data, cls=cls: deserialize_message(data, cls)
        if decode == "rclpy":
            raise BagError(self.path, f"topic {channel.topic}: type {schema.name} is not installed")
        from mcap_ros2.decoder import DecoderFactory

        decoder = DecoderFactory().decoder_for(MESSAGE_ENCODING, schema)
        if decoder is None:
            raise BagError(self.path, f"topic {channel.topic}: no decoder for {schema.name}")
        return decoder


def _tell(stream) -> str:
    try:
        return str(stream.tell())
    except (OSError, ValueError):
        return "?"


def _describe(error: BaseException) -> str:
    text = str(error)
    return f"{type(error).__name__}: {text}" if text else type(error).__name__


def open_bag(path: str | os.PathLike, *, full_check: bool = False) -> Bag:
    """Opens a ROS 2 MCAP file from its summary section: the header, the footer and the summary
    (schemas, channels, statistics, chunk indexes), a few kilobytes whatever the file's size.

    What is checked here: the start and end markers (a file cut at any byte has lost its end
    marker), the footer and the summary's CRC. The data itself (chunk CRCs, decompression, records) is checked when it is
    read: `Bag.messages` raises BagError("... is truncated or corrupt ...") at the first bad
    chunk. A file without a summary or statistics (allowed by MCAP, though `ros2 bag record`
    always writes them) is read from its first to its last byte instead, and so is every file
    with `full_check=True`. Raises BagError."""
    path = Path(path)
    problem = input_file_problem(path, "MCAP file")
    if problem:
        raise BagError(path, problem)
    size = path.stat().st_size
    try:
        stream = open(path, "rb")
    except OSError as error:
        raise BagError(path, f"cannot be opened ({error.strerror})") from None
    with stream:
        head = stream.read(len(MCAP_MAGIC))
        if head != MCAP_MAGIC:
            if MCAP_MAGIC.startswith(head):
                raise BagError(path, f"is truncated: only {size} bytes, less than the MCAP "
                                     f"start marker")
            raise BagError(path, f"is not an MCAP file (it does not start with the MCAP magic "
                                 f"bytes; first bytes: {head[:8]!r})")
        stream.seek(-len(MCAP_MAGIC), io.SEEK_END)
        if size < 2 * len(MCAP_MAGIC) or stream.read() != MCAP_MAGIC:
            raise BagError(path, f"is truncated or unfinished: no MCAP end marker after {size} "
                                 f"bytes (the writer was stopped before closing the file, or the "
                                 f"file was cut)")
        if not full_check:
            bag = _from_summary(path, stream, size)
            if bag is not None:
                return bag
        stream.seek(0)
        return _scan(path, stream, size)


# A footer record: opcode (1), record length (8), summary start (8), summary offset start (8),
# summary CRC (4).
_FOOTER = struct.Struct("<BQQQI")


_SUMMARY_RECORDS = {Opcode.SCHEMA: Schema, Opcode.CHANNEL: Channel,
                    Opcode.STATISTICS: Statistics}


def _summary_records(data: bytes) -> list:
    """The schemas, channels and statistics of a summary section; the rest (one chunk index
    per chunk: thousands in a large bag) is stepped over, so opening does not grow with the
    file. Raises McapError for a record that runs past the section."""
    records, position = [], 0
    while position < len(data):
        if position + 9 > len(data):
            raise McapError(f"summary record header cut at byte {position} of {len(data)}")
        opcode, length = struct.unpack_from("<BQ", data, position)
        end = position + 9 + length
        if end > len(data):
            raise McapError(f"summary record of {length} bytes runs past the section")
        kind = _SUMMARY_RECORDS.get(opcode)
        if kind is not None:
            records.append(kind.read(ReadDataStream(io.BytesIO(data[position + 9:end]))))
        position = end
    return records


def _from_summary(path: Path, stream, size: int) -> Bag | None:
    """The Bag described by the file's summary section, None when the file has none (or no
    statistics) and must be scanned. Raises BagError for a footer or summary that is wrong."""
    footer_start = size - len(MCAP_MAGIC) - _FOOTER.size
    header_end = len(MCAP_MAGIC) + 9
    if footer_start < header_end:
        raise BagError(path, f"is truncated or corrupt ({size} bytes: too short for an MCAP "
                             f"header and footer)")
    stream.seek(footer_start)
    footer = stream.read(_FOOTER.size)
    opcode, length, summary_start, _, summary_crc = _FOOTER.unpack(footer)
    if opcode != Opcode.FOOTER or length != _FOOTER.size - 9:
        raise BagError(path, f"is truncated or corrupt (no MCAP footer record before the end "
                             f"marker, at byte {footer_start} of {size})")
    if summary_start == 0:
        return None
    if not header_end <= summary_start <= footer_start:
        raise BagError(path, f"is truncated or corrupt (the footer puts the summary at byte "
                             f"{summary_start}, outside the file's {size} bytes)")
    stream.seek(summary_start)
    summary_bytes = stream.read(footer_start - summary_start)
    # The CRC covers the summary and the footer up to the CRC field.
    if summary_crc and zlib.crc32(footer[:-4], zlib.crc32(summary_bytes)) != summary_crc:
        raise BagError(path, "is corrupt (the summary section's CRC does not match)")
    try:
        stream.seek(0)
        header = next(StreamReader(stream, skip_magic=False).records)
        records = _summary_records(summary_bytes)
    except Exception as error:  # noqa: BLE001 - any parse failure of these few records
        raise BagError(path, f"is truncated or corrupt (unreadable header or summary: "
                             f"{_describe(error)})") from None
    if not isinstance(header, Header):
        raise BagError(path, "is corrupt (its first record is not an MCAP header)")
    schemas = {r.id: r for r in records if isinstance(r, Schema)}
    channels = {r.id: r for r in records if isinstance(r, Channel)}
    statistics = next((r for r in records if isinstance(r, Statistics)), None)
    if statistics is None:
        return None
    unknown = set(statistics.channel_message_counts) - set(channels)
    if unknown:
        raise BagError(path, f"is corrupt (message counts for unknown channel(s) "
                             f"{sorted(unknown)})")
    return _bag(path, header, schemas, channels, statistics.channel_message_counts,
                statistics.message_start_time, statistics.message_end_time,
                statistics.message_count)


def _scan(path: Path, stream, size: int) -> Bag:
    """Reads every record from the first to the last byte (chunk CRCs included) and checks that
    the stream ends exactly at the footer's magic."""
    header: Header | None = None
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    counts: dict[int, int] = {}
    start_ns, end_ns, total = None, None, 0
    footer_seen = False
    try:
        for record in StreamReader(stream, validate_crcs=True).records:
            if isinstance(record, Header):
                header = record
            elif isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel):
                channels[record.id] = record
            elif isinstance(record, Message):
                if record.channel_id not in channels:
                    raise McapError(f"message for unknown channel {record.channel_id}")
                counts[record.channel_id] = counts.get(record.channel_id, 0) + 1
                total += 1
                start_ns = record.log_time if start_ns is None else min(start_ns, record.log_time)
                end_ns = record.log_time if end_ns is None else max(end_ns, record.log_time)
            elif isinstance(record, Footer):
                footer_seen = True
    except Exception as error:  # noqa: BLE001 - any parse failure of a cut/corrupt file is one BagError
        where = stream.tell() if not stream.closed else size
        raise BagError(path, f"is truncated or corrupt (unreadable at byte {where} of {size}: "
                             f"{_describe(error)})") from None
    if header is None or not footer_seen:
        raise BagError(path, "is truncated or corrupt (no header or footer record)")
    trailing = size - stream.tell()
    if trailing:
        raise BagError(path, f"is corrupt: {trailing} bytes after the MCAP end marker")
    # The summary (written by the writer's finish) must parse too: readers seek through it.
    try:
        stream.seek(0)
        make_reader(stream).get_summary()
    except Exception as error:  # noqa: BLE001
        raise BagError(path, f"has a corrupt summary section ({_describe(error)})") from None
    return _bag(path, header, schemas, channels, counts, start_ns or 0, end_ns or 0, total)


def _bag(path: Path, header: Header, schemas: dict[int, Schema], channels: dict[int, Channel],
         counts: dict[int, int], start_ns: int, end_ns: int, total: int) -> Bag:
    topics: dict[str, TopicInfo] = {}
    texts: dict[str, str] = {}
    for channel_id, channel in channels.items():
        schema = schemas.get(channel.schema_id)
        type_name = schema.name if schema is not None else ""
        if schema is not None:
            texts[type_name] = schema.data.decode(errors="replace")
        previous = topics.get(channel.topic)
        count = counts.get(channel_id, 0) + (previous.message_count if previous else 0)
        topics[channel.topic] = TopicInfo(channel.topic, type_name, count,
                                          channel.message_encoding,
                                          schema.encoding if schema is not None else "")
    return Bag(path, header, topics, texts, start_ns, end_ns, total)


def iter_messages(path: str | os.PathLike, topics: Iterable[str] | None = None, *,
                  decode: str | None = "auto") -> Iterator[BagMessage]:
    """open_bag(path).messages(topics): (topic, type_name, log_time_ns, msg, raw) tuples in
    log-time order."""
    yield from open_bag(path).messages(topics, decode=decode)
