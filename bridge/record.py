"""MCAP recording and reading of ROS 2 CDR traffic.

The recorder writes each topic's CDR bytes exactly as received, with ``ros2msg`` schemas
(the full ``.msg`` text with its dependencies, as rosbag2 writes it) and ``cdr`` message
encoding, so Foxglove and ``ros2 bag`` open the files directly.

Crash safety is the reason for the design below. Chunks are closed by this class (by
size, ~1 MiB, or by log-time span) rather than by the mcap library, and each finished
chunk goes to the operating system with an unbuffered ``os.write``: a recorder killed
with SIGKILL leaves a file whose every finished chunk is complete (each chunk carries its
own schema and channel records). :func:`read_mcap` reads such a file up to its last
complete chunk and warns about the truncation.

This module must not import ``cosim`` or ``mujoco`` (sim-to-real seam): it records the
real robot just as well.
"""

from __future__ import annotations

import json
import logging
import os
import threading
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any, NamedTuple

from mcap.exceptions import EndOfFile, McapError
from mcap.records import Channel, Chunk, Message, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer

log = logging.getLogger(__name__)

DEFAULT_CHUNK_SIZE = 1 << 20
DEFAULT_CHUNK_SPAN_NS = 1_000_000_000
_MSG_OVERHEAD = 31  # opcode, length, channel id, sequence, two timestamps
_MSG_DIR = Path(__file__).resolve().parent / "msg"


class RecordedMessage(NamedTuple):
    """One message as read back: the topic (ROS name, leading slash), its type, bytes, time."""

    topic: str
    msgtype: str
    data: bytes
    log_time_ns: int


def normalize_msgtype(msgtype: str) -> str:
    """``sensor_msgs/Image`` and ``sensor_msgs/msg/Image`` -> ``sensor_msgs/msg/Image``."""
    parts = msgtype.strip("/").split("/")
    if len(parts) == 2:
        return f"{parts[0]}/msg/{parts[1]}"
    if len(parts) == 3 and parts[1] == "msg":
        return "/".join(parts)
    raise ValueError(f"expected a ROS 2 message type like 'pkg/msg/Name', got {msgtype!r}")


def normalize_topic(topic: str) -> str:
    """A Zenoh key (``scout/odom``) or ROS name (``/scout/odom``) -> ROS name with one slash."""
    t = topic.strip()
    if not t or t == "/":
        raise ValueError(f"expected a topic name, got {topic!r}")
    return "/" + t.lstrip("/")


def ros2msg_text(store: Any, msgtype: str) -> str:
    """The ``ros2msg`` schema text of ``msgtype`` (with its dependencies), as MCAP and Foxglove want it."""
    try:
        text, _ = store.generate_msgdef(msgtype, ros_version=2)
    except Exception as exc:  # rosbags raises several types for unknown names
        raise ValueError(
            f"message type {msgtype!r} is not in the typestore (custom types go in bridge/msg/)"
        ) from exc
    return text


def _register_msg_dir(store: Any, root: Path) -> None:
    """Registers ``root/<pkg>/**/<Name>.msg`` as ``<pkg>/msg/<Name>`` (fallback typestore only)."""
    from rosbags.typesys import get_types_from_msg

    types: dict[str, Any] = {}
    for path in sorted(root.glob("*/**/*.msg")) + sorted(root.glob("*/*.msg")):
        pkg = path.relative_to(root).parts[0]
        types.update(get_types_from_msg(path.read_text(encoding="utf-8"), f"{pkg}/msg/{path.stem}"))
    if types:
        store.register(types)


def default_typestore() -> Any:
    """The project's typestore (``bridge.messages.typestore()``, with the custom messages)
    when it exists, otherwise ROS 2 Humble plus the ``.msg`` files under ``bridge/msg``."""
    try:
        from bridge import messages  # optional: owned by the node runtime

        factory = getattr(messages, "typestore", None)
        if callable(factory):
            return factory()
    except ImportError:
        pass
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    if _MSG_DIR.is_dir():
        _register_msg_dir(store, _MSG_DIR)
    return store


class _DirectSink:
    """A write-only file object with no user-space buffer: every ``write`` reaches the OS.

    The mcap writer calls ``write`` once per flushed record group (header, chunk, message
    indexes), so this costs one system call per chunk, and SIGKILL cannot lose a chunk
    that ``write`` has returned from.
    """

    def __init__(self, path: Path) -> None:
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        self._pos = 0

    def write(self, data: bytes) -> int:
        view = memoryview(data)
        while view:
            n = os.write(self._fd, view)
            view = view[n:]
        self._pos += len(data)
        return len(data)

    def tell(self) -> int:
        return self._pos

    def flush(self) -> None:
        pass

    def fsync(self) -> None:
        os.fsync(self._fd)

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1


_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}


class McapRecorder:
    """Writes ROS 2 CDR messages into an MCAP file, crash-safe at chunk granularity.

    ``write`` is thread-safe (Zenoh callbacks arrive on several threads). A chunk is closed
    when its payload exceeds ``chunk_size`` bytes or its log times span more than
    ``chunk_span_ns``; :attr:`durable_messages` counts the messages in closed chunks.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        typestore: Any | None = None,
        chunk_size: int = DEFAULT_CHUNK_SIZE,
        chunk_span_ns: int | None = DEFAULT_CHUNK_SPAN_NS,
        compression: str = "zstd",
        profile: str = "ros2",
    ) -> None:
        if compression not in _COMPRESSION:
            raise ValueError(f"compression: expected one of {', '.join(_COMPRESSION)}, got {compression!r}")
        if chunk_size <= 0:
            raise ValueError(f"chunk_size: expected a positive number of bytes, got {chunk_size}")
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._store = typestore if typestore is not None else default_typestore()
        self._sink = _DirectSink(self.path)
        # The library's own chunking is switched off (huge size): this class decides.
        self._writer = Writer(self._sink, chunk_size=1 << 62, compression=_COMPRESSION[compression])
        self._writer.start(profile=profile, library="scout-dock-cosim bridge.record")
        self._chunk_size = chunk_size
        self._chunk_span_ns = chunk_span_ns
        self._schemas: dict[str, int] = {}
        self._channels: dict[tuple[str, str], int] = {}
        self._sequence: dict[int, int] = {}
        self._pending_bytes = 0
        self._pending_messages = 0
        self._pending_first_ns: int | None = None
        self._durable = 0
        self._total = 0
        self._closed = False
        self._lock = threading.Lock()

    # ---- registration --------------------------------------------------------------

    def _schema_id(self, msgtype: str) -> int:
        sid = self._schemas.get(msgtype)
        if sid is None:
            text = ros2msg_text(self._store, msgtype)
            sid = self._writer.register_schema(name=msgtype, encoding="ros2msg", data=text.encode())
            self._schemas[msgtype] = sid
        return sid

    def _channel_id(self, topic: str, msgtype: str, encoding: str, schema_id: int) -> int:
        cid = self._channels.get((topic, msgtype))
        if cid is None:
            cid = self._writer.register_channel(topic=topic, message_encoding=encoding, schema_id=schema_id)
            self._channels[(topic, msgtype)] = cid
            self._sequence[cid] = 0
        return cid

    # ---- writing ---------------------------------------------------------------------

    def write(
        self,
        topic: str,
        msgtype: str,
        cdr_bytes: bytes,
        log_time_ns: int,
        publish_time_ns: int | None = None,
    ) -> None:
        """Records one CDR message. ``topic`` may be a Zenoh key or a ROS name; it is stored
        as a ROS name (``/scout/odom``), which is what ROS 2 tools expect."""
        topic = normalize_topic(topic)
        msgtype = normalize_msgtype(msgtype)
        with self._lock:
            self._check_open()
            cid = self._channel_id(topic, msgtype, "cdr", self._schema_id(msgtype))
            self._add(cid, bytes(cdr_bytes), log_time_ns, publish_time_ns)

    def write_json(self, topic: str, obj: Any, log_time_ns: int, schema_name: str = "cosim/Event") -> None:
        """Records a JSON message (``json`` encoding, free schema): fault and run events
        that have no ROS type. Foxglove shows them in its raw-message panel."""
        topic = normalize_topic(topic)
        with self._lock:
            self._check_open()
            sid = self._schemas.get("json:" + schema_name)
            if sid is None:
                schema = json.dumps({"type": "object", "title": schema_name}).encode()
                sid = self._writer.register_schema(name=schema_name, encoding="jsonschema", data=schema)
                self._schemas["json:" + schema_name] = sid
            cid = self._channel_id(topic, schema_name, "json", sid)
            data = json.dumps(obj, sort_keys=True, separators=(",", ":")).encode()
            self._add(cid, data, log_time_ns, None)

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """A metadata record (scenario name, seed, ...), written with the file's summary."""
        with self._lock:
            self._check_open()
            self._writer.add_metadata(name, {str(k): str(v) for k, v in data.items()})

    def _add(self, cid: int, data: bytes, log_time_ns: int, publish_time_ns: int | None) -> None:
        publish = log_time_ns if publish_time_ns is None else publish_time_ns
        for name, t in (("log_time_ns", log_time_ns), ("publish_time_ns", publish)):
            if not 0 <= int(t) < 1 << 64:  # checked before the chunk builder sees a byte
                raise ValueError(f"{name}: expected a time in [0, 2**64) ns, got {t}")
        seq = self._sequence[cid]
        self._sequence[cid] = seq + 1
        self._writer.add_message(
            channel_id=cid,
            log_time=int(log_time_ns),
            data=data,
            publish_time=int(publish),
            sequence=seq & 0xFFFFFFFF,
        )
        self._total += 1
        self._pending_messages += 1
        self._pending_bytes += len(data) + _MSG_OVERHEAD
        if self._pending_first_ns is None:
            self._pending_first_ns = log_time_ns
        span = abs(log_time_ns - self._pending_first_ns)
        if self._pending_bytes >= self._chunk_size or (
            self._chunk_span_ns is not None and span >= self._chunk_span_ns
        ):
            self._close_chunk()

    def _close_chunk(self) -> None:
        if self._pending_messages == 0:
            return
        self._writer.flush()  # finalizes the chunk and its message indexes -> _DirectSink
        self._durable += self._pending_messages
        self._pending_messages = 0
        self._pending_bytes = 0
        self._pending_first_ns = None

    def flush(self) -> None:
        """Closes the chunk in progress: everything written so far survives a crash."""
        with self._lock:
            self._check_open()
            self._close_chunk()

    def _check_open(self) -> None:
        if self._closed:
            raise ValueError(f"recorder for {self.path} is closed")

    @property
    def durable_messages(self) -> int:
        """Messages in finished chunks: what a reader finds if this process dies now."""
        return self._durable

    @property
    def message_count(self) -> int:
        return self._total

    def close(self) -> None:
        """Finishes the file (summary, indexes, footer). Idempotent."""
        with self._lock:
            if self._closed:
                return
            self._close_chunk()
            self._writer.finish()
            self._sink.fsync()
            self._sink.close()
            self._closed = True

    def __enter__(self) -> McapRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# ---- reading -----------------------------------------------------------------------------


class _ExactReader:
    """Read side of a file that never returns a short read: it raises ``EndOfFile`` instead.

    mcap's stream reader only detects an empty read; a record cut in half by a crash would
    otherwise be parsed from partial bytes.
    """

    def __init__(self, fh: Any) -> None:
        self._fh = fh

    def read(self, n: int = -1) -> bytes:
        data = self._fh.read(n)
        if n is not None and n >= 0 and len(data) != n:
            raise EndOfFile()
        return data


MCAP_MAGIC = b"\x89MCAP0\r\n"
MAX_RECORD_BYTES = 256 << 20
"""No record is read past this size, nor past the bytes the file has left (a length field cannot
make a 7 KB file allocate 500 MB)."""
CHUNK_BUDGET_BYTES = 16 << 20
CHUNK_MAX_EXPANSION = 200
"""A chunk may decompress to at most max(CHUNK_BUDGET_BYTES, CHUNK_MAX_EXPANSION x its compressed
size), capped at MAX_RECORD_BYTES: this project's chunks are about 1 MB of messages (images
compress 2-10x, zeros of an empty LiDAR frame a few hundred times at most)."""


class NotMcapError(McapError):
    """The file is not an MCAP recording at all (empty, or no MCAP magic at its start)."""


def _check_magic(fh: Any, path: str | Path) -> int:
    """The file's size; :class:`NotMcapError` for an empty file or one without the MCAP magic."""
    size = os.fstat(fh.fileno()).st_size
    head = fh.read(len(MCAP_MAGIC))
    fh.seek(0)
    if size == 0:
        raise NotMcapError(f"{path}: an empty file, not an MCAP recording")
    if head != MCAP_MAGIC:
        raise NotMcapError(f"{path}: not an MCAP recording (it does not start with the MCAP magic)")
    return size


def check_mcap(path: str | Path) -> None:
    """:class:`NotMcapError` unless ``path`` starts as an MCAP recording (before any work on it)."""
    with open(path, "rb") as fh:
        _check_magic(fh, path)


def _bounded_records(fh: Any, size: int, validate_crcs: bool, emit_chunks: bool = False) -> Iterator[Any]:
    """The file's records, no record longer than the file's remaining bytes or MAX_RECORD_BYTES and
    no chunk decompressed beyond its budget; ``emit_chunks``: chunks as they are, checked."""
    reader = StreamReader(
        _ExactReader(fh),
        emit_chunks=True,
        validate_crcs=validate_crcs,
        record_size_limit=min(size, MAX_RECORD_BYTES),
    )
    for record in reader.records:
        if not isinstance(record, Chunk):
            yield record
            continue
        budget = min(MAX_RECORD_BYTES, max(CHUNK_BUDGET_BYTES, CHUNK_MAX_EXPANSION * len(record.data)))
        if record.uncompressed_size > budget:
            raise McapError(
                f"a chunk of {len(record.data)} bytes claims {record.uncompressed_size} bytes "
                f"uncompressed, more than the {budget} allowed"
            )
        if emit_chunks:
            yield record
        else:
            yield from breakup_chunk(record, validate_crc=validate_crcs)


def read_mcap(
    path: str | Path, topics: Iterable[str] | None = None, strict: bool = False
) -> Iterator[RecordedMessage]:
    """Yields ``(topic, msgtype, data, log_time_ns)`` in file order.

    Streams the file record by record (no summary needed), so it reads a file whose writer
    was killed: every complete chunk is returned, and a warning says where the file ends.
    ``strict``: a file cut short or damaged anywhere raises :class:`McapError` instead (after
    yielding what came before), for readers that need the whole recording.
    ``topics`` filters by topic (Zenoh keys or ROS names). A file that is no MCAP at all (empty, or
    no MCAP magic) raises :class:`NotMcapError` either way. Reading is bounded
    (:data:`MAX_RECORD_BYTES`, :data:`CHUNK_MAX_EXPANSION`).
    """
    wanted = None if topics is None else {normalize_topic(t) for t in topics}
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    count = 0
    finished = False
    with open(path, "rb") as fh:
        size = _check_magic(fh, path)
        try:
            for record in _bounded_records(fh, size, validate_crcs=True):
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Message):
                    channel = channels.get(record.channel_id)
                    if channel is None:
                        raise McapError(f"message on unknown channel {record.channel_id}")
                    if wanted is not None and channel.topic not in wanted:
                        continue
                    schema = schemas.get(channel.schema_id)
                    msgtype = schema.name if schema is not None else ""
                    count += 1
                    yield RecordedMessage(channel.topic, msgtype, record.data, record.log_time)
            finished = True
        except EndOfFile:
            if strict:
                raise McapError(
                    f"{path}: the recording ends early (truncated after {count} messages; a recorder "
                    "that was killed leaves such a file)"
                ) from None
            log.warning(
                "%s: file ends early (writer killed?); read %d messages up to the last complete chunk",
                path,
                count,
            )
        except Exception as exc:  # a damaged chunk: CRC, decompression, bad record
            # Only parsing runs inside this try (consumer code runs outside the generator),
            # so this catches damage, not bugs of the caller.
            if strict:
                raise McapError(
                    f"{path}: not a readable MCAP recording ({type(exc).__name__}: {exc}; "
                    f"{count} messages read before it)"
                ) from None
            log.warning(
                "%s: damaged record (%s: %s); read %d messages before it",
                path,
                type(exc).__name__,
                exc,
                count,
            )
    if finished:
        log.debug("%s: read %d messages", path, count)


def mcap_info(path: str | Path) -> dict[str, Any]:
    """Schemas, channels and message counts per topic of a (possibly truncated) file."""
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    counts: dict[str, int] = {}
    with open(path, "rb") as fh:
        size = _check_magic(fh, path)
        try:
            for record in _bounded_records(fh, size, validate_crcs=False):
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Message):
                    topic = channels[record.channel_id].topic
                    counts[topic] = counts.get(topic, 0) + 1
        except Exception:  # truncated or damaged: report what was readable
            log.debug("%s: stopped at an incomplete or damaged record", path)
    return {
        "schemas": {s.name: {"encoding": s.encoding, "data": s.data.decode()} for s in schemas.values()},
        "channels": {
            c.topic: {"message_encoding": c.message_encoding, "schema": schemas[c.schema_id].name}
            for c in channels.values()
            if c.schema_id in schemas
        },
        "counts": counts,
    }


class ChannelSize(NamedTuple):
    """What one topic costs in a file: messages, their bytes, and their share of the disk."""

    topic: str
    messages: int
    message_bytes: int
    disk_bytes: float


def channel_sizes(path: str | Path) -> tuple[list[ChannelSize], dict[str, int]]:
    """Bytes per topic of an MCAP, biggest first, and the file's totals.

    ``message_bytes`` sums the messages' payloads (CDR as stored, before chunk compression);
    ``disk_bytes`` is the topic's share of the compressed chunks, each chunk's compressed size
    split over its messages in proportion to their payloads (chunks mix topics, so this is an
    estimate; compressible and incompressible topics in one chunk get the chunk's mean ratio).
    Totals: ``file``, ``chunks``, ``chunk_bytes`` (compressed), ``chunk_uncompressed_bytes``.
    """
    topics: dict[int, str] = {}
    count: dict[str, int] = {}
    raw: dict[str, int] = {}
    disk: dict[str, float] = {}
    totals = {"file": os.path.getsize(path), "chunks": 0, "chunk_bytes": 0, "chunk_uncompressed_bytes": 0}

    def add(record: Any, ratio: float) -> None:
        if isinstance(record, Channel):
            topics[record.id] = record.topic
        elif isinstance(record, Message):
            topic = topics.get(record.channel_id, f"#{record.channel_id}")
            count[topic] = count.get(topic, 0) + 1
            raw[topic] = raw.get(topic, 0) + len(record.data)
            disk[topic] = disk.get(topic, 0.0) + len(record.data) * ratio

    with open(path, "rb") as fh:
        size = _check_magic(fh, path)
        try:
            for record in _bounded_records(fh, size, validate_crcs=False, emit_chunks=True):
                if isinstance(record, Chunk):
                    totals["chunks"] += 1
                    totals["chunk_bytes"] += len(record.data)
                    totals["chunk_uncompressed_bytes"] += record.uncompressed_size
                    ratio = len(record.data) / max(1, record.uncompressed_size)
                    for inner in breakup_chunk(record, validate_crc=True):
                        add(inner, ratio)
                else:
                    add(record, 1.0)
        except Exception:  # truncated or damaged: report what was readable
            log.debug("%s: stopped at an incomplete or damaged record", path)
    rows = [ChannelSize(t, count[t], raw[t], disk[t]) for t in raw]
    rows.sort(key=lambda r: r.disk_bytes, reverse=True)
    return rows, totals


def format_channel_sizes(rows: list[ChannelSize], totals: dict[str, int]) -> str:
    """The table ``python -m bridge.record FILE`` prints."""
    mb = 1e6
    lines = [
        f"file {totals['file'] / mb:.1f} MB; {totals['chunks']} chunks, "
        f"{totals['chunk_uncompressed_bytes'] / mb:.1f} MB of records compressed to "
        f"{totals['chunk_bytes'] / mb:.1f} MB",
        f"{'topic':64s} {'messages':>8s} {'payload MB':>10s} {'on disk MB':>10s} {'KB/msg':>8s}",
    ]
    for r in rows:
        lines.append(
            f"{r.topic:64s} {r.messages:8d} {r.message_bytes / mb:10.2f} {r.disk_bytes / mb:10.2f}"
            f" {r.message_bytes / max(1, r.messages) / 1e3:8.1f}"
        )
    return "\n".join(lines)


if __name__ == "__main__":  # python -m bridge.record FILE.mcap ...: bytes per topic
    import sys

    for arg in sys.argv[1:]:
        print(arg)
        print(format_channel_sizes(*channel_sizes(arg)))
