"""A crash-tolerant MCAP file writer and its recovery scan (pure: no rclpy).

The file follows the MCAP format (https://mcap.dev/spec, ``ros2`` profile) exactly as
rosbag2's MCAP storage plugin lays it out, so ``ros2 bag``, Foxglove, PlotJuggler,
rosbags' reader and the ``mcap`` library read it:

* header; schemas and channels as top-level records as soon as a topic is added;
* messages in uncompressed chunks, each followed by its message-index records;
* at close: data-end, the summary (schemas, channels, chunk indexes, statistics, the
  ``rosbag2`` metadata record and its index) and the footer.

Crash safety. A chunk is held in memory until :meth:`McapFile.flush` (the bag
writer calls it when ``chunk_size`` bytes are pending and every ``flush_interval``
seconds); it then goes to the file in one ``write`` call (optionally ``fsync``-ed).
A SIGKILL therefore loses only the chunk in memory, and a power loss only what the
OS had not written yet. :func:`recover_mcap` scans what is on disk, drops a torn
trailing record, re-creates a missing message index and appends data-end, summary
and footer: every complete chunk is kept.
"""

from __future__ import annotations

import os
import struct
import zlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO, NamedTuple

from finger_sim.errors import BagError

MAGIC = b"\x89MCAP0\r\n"
PROFILE = "ros2"

OP_HEADER = 0x01
OP_FOOTER = 0x02
OP_SCHEMA = 0x03
OP_CHANNEL = 0x04
OP_MESSAGE = 0x05
OP_CHUNK = 0x06
OP_MESSAGE_INDEX = 0x07
OP_CHUNK_INDEX = 0x08
OP_STATISTICS = 0x0B
OP_METADATA = 0x0C
OP_METADATA_INDEX = 0x0D
OP_SUMMARY_OFFSET = 0x0E
OP_DATA_END = 0x0F

_REC = struct.Struct("<BQ")
_MSG_HEAD = struct.Struct("<BQHIQQ")  # opcode, length, channel, sequence, log, publish time
_MSG_FIXED = 2 + 4 + 8 + 8


class McapFormatError(BagError, ValueError):
    """An MCAP file is not one this module can read or recover."""


def _str(text: str) -> bytes:
    data = text.encode()
    return struct.pack("<I", len(data)) + data


def _map(entries: Mapping[str, str]) -> bytes:
    body = b"".join(_str(k) + _str(v) for k, v in sorted(entries.items()))
    return struct.pack("<I", len(body)) + body


def _record(op: int, body: bytes) -> bytes:
    return _REC.pack(op, len(body)) + body


class Schema(NamedTuple):
    """An MCAP schema record: ``name`` is the ROS type, ``data`` its definition text."""

    id: int
    name: str
    encoding: str
    data: bytes


class Channel(NamedTuple):
    """An MCAP channel record; ``metadata`` holds ``offered_qos_profiles`` and
    ``topic_type_hash`` as rosbag2 writes them."""

    id: int
    schema_id: int
    topic: str
    message_encoding: str
    metadata: dict[str, str]


def schema_record(schema: Schema) -> bytes:
    """The encoded schema record."""
    body = struct.pack("<H", schema.id) + _str(schema.name) + _str(schema.encoding)
    return _record(OP_SCHEMA, body + struct.pack("<I", len(schema.data)) + schema.data)


def channel_record(channel: Channel) -> bytes:
    """The encoded channel record."""
    body = struct.pack("<HH", channel.id, channel.schema_id) + _str(channel.topic)
    return _record(OP_CHANNEL, body + _str(channel.message_encoding) + _map(channel.metadata))


@dataclass
class ChunkStats:
    """What the summary needs to know about one chunk already on disk.

    Attributes:
        start_ns, end_ns: earliest and latest message log time in the chunk (ns).
        offset, length: where the chunk record starts in the file and its size (bytes).
        index_offsets: channel id -> file offset of its message-index record.
        index_length: bytes of message-index records after the chunk.
        uncompressed_size: bytes of records in the chunk.
        counts: channel id -> messages in the chunk.
    """

    start_ns: int
    end_ns: int
    offset: int
    length: int
    index_offsets: dict[int, int]
    index_length: int
    uncompressed_size: int
    counts: dict[int, int]

    def index_record(self) -> bytes:
        """The chunk-index record of the summary."""
        offsets = b"".join(struct.pack("<HQ", c, o) for c, o in sorted(self.index_offsets.items()))
        body = struct.pack("<QQQQ", self.start_ns, self.end_ns, self.offset, self.length)
        body += struct.pack("<I", len(offsets)) + offsets + struct.pack("<Q", self.index_length)
        body += _str("") + struct.pack("<QQ", self.uncompressed_size, self.uncompressed_size)
        return _record(OP_CHUNK_INDEX, body)


@dataclass
class McapContents:
    """Everything the summary is built from (filled by the writer or by a scan)."""

    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    chunks: list[ChunkStats] = field(default_factory=list)

    def channel_counts(self) -> dict[int, int]:
        """Channel id -> messages over all chunks."""
        out: dict[int, int] = dict.fromkeys(self.channels, 0)
        for chunk in self.chunks:
            for cid, n in chunk.counts.items():
                out[cid] = out.get(cid, 0) + n
        return out

    def time_range(self) -> tuple[int, int]:
        """(first, last) message log time in ns; (0, 0) without messages."""
        timed = [c for c in self.chunks if sum(c.counts.values())]
        if not timed:
            return 0, 0
        return min(c.start_ns for c in timed), max(c.end_ns for c in timed)


def _write_all(fd: BinaryIO, data: bytes | bytearray | memoryview) -> None:
    view = memoryview(data)
    while view:
        written = fd.write(view)
        if written is None:  # pragma: no cover - only for non-blocking files
            continue
        view = view[written:]


def summary_bytes(contents: McapContents, summary_start: int, rosbag2_metadata: str | None) -> bytes:
    """The data section's tail (the ``rosbag2`` metadata record, data-end), the summary
    section and the footer, for a data section whose messages end at ``summary_start``.

    Args:
        contents: schemas, channels and chunks of the data section.
        summary_start: file offset (bytes) where these bytes will be written.
        rosbag2_metadata: YAML text for the ``rosbag2`` metadata record, or None.

    Returns:
        The bytes to append, ending with the closing magic.
    """
    metadata_offset = summary_start
    metadata_rec = b""
    if rosbag2_metadata is not None:
        metadata_rec = _record(OP_METADATA, _str("rosbag2") + _map({"serialized_metadata": rosbag2_metadata}))
    out = bytearray(metadata_rec + _record(OP_DATA_END, struct.pack("<I", 0)))
    groups: list[tuple[int, int, int]] = []
    summary_offset = summary_start + len(out)

    def group(op: int, blob: bytes) -> None:
        if blob:
            groups.append((op, summary_start + len(out), len(blob)))
            out.extend(blob)

    group(OP_SCHEMA, b"".join(schema_record(s) for _, s in sorted(contents.schemas.items())))
    group(OP_CHANNEL, b"".join(channel_record(c) for _, c in sorted(contents.channels.items())))
    group(OP_CHUNK_INDEX, b"".join(c.index_record() for c in contents.chunks))
    if metadata_rec:
        body = struct.pack("<QQ", metadata_offset, len(metadata_rec)) + _str("rosbag2")
        group(OP_METADATA_INDEX, _record(OP_METADATA_INDEX, body))
    counts = contents.channel_counts()
    start, end = contents.time_range()
    cmap = b"".join(struct.pack("<HQ", c, n) for c, n in sorted(counts.items()))
    stats = struct.pack(
        "<QHIIIIQQ",
        sum(counts.values()),
        len(contents.schemas),
        len(contents.channels),
        0,
        1 if metadata_rec else 0,
        len(contents.chunks),
        start,
        end,
    )
    group(OP_STATISTICS, _record(OP_STATISTICS, stats + struct.pack("<I", len(cmap)) + cmap))
    offsets_start = summary_start + len(out)
    for op, start_at, length in groups:
        out += _record(OP_SUMMARY_OFFSET, struct.pack("<BQQ", op, start_at, length))
    out += _record(OP_FOOTER, struct.pack("<QQI", summary_offset, offsets_start, 0))
    out += MAGIC
    return bytes(out)


class McapFile:
    """Writes one MCAP file of a rosbag2 bag.

    Args:
        path: the file to create (must not exist).
        fsync: ``fsync`` the file after every chunk (survives power loss, costs I/O).
        library: the header's library string.

    Raises:
        BagError: the file exists or cannot be created.
    """

    def __init__(self, path: Path, *, fsync: bool = False, library: str = "finger_sim") -> None:
        self.path = Path(path)
        try:
            self._fd: BinaryIO | None = open(self.path, "xb", buffering=0)  # noqa: SIM115
        except OSError as err:
            raise BagError(f"cannot create {self.path}: {err}") from err
        self.fsync = fsync
        self.contents = McapContents()
        self._offset = 0
        self._chunk = bytearray()
        self._index: dict[int, list[tuple[int, int]]] = {}
        self._chunk_start = 2**63 - 1
        self._chunk_end = 0
        self._seq: dict[int, int] = {}
        self._emit(MAGIC + _record(OP_HEADER, _str(PROFILE) + _str(library)))

    @property
    def size(self) -> int:
        """Bytes on disk plus the pending chunk."""
        return self._offset + len(self._chunk)

    @property
    def pending_bytes(self) -> int:
        """Bytes of messages not yet written to the file."""
        return len(self._chunk)

    def _emit(self, data: bytes | bytearray) -> None:
        if self._fd is None:
            raise BagError(f"{self.path} is closed")
        _write_all(self._fd, data)
        self._offset += len(data)

    def add_schema(self, schema: Schema) -> None:
        """Write a schema record (before the channels that use it)."""
        self.contents.schemas[schema.id] = schema
        self._emit(schema_record(schema))

    def add_channel(self, channel: Channel) -> None:
        """Write a channel record (before its messages)."""
        self.contents.channels[channel.id] = channel
        self._seq[channel.id] = 0
        self._emit(channel_record(channel))

    def write(self, channel_id: int, log_time_ns: int, data: bytes | memoryview) -> None:
        """Append one serialized message to the pending chunk.

        Args:
            channel_id: a channel added with :meth:`add_channel`.
            log_time_ns: receive time, ns since the epoch.
            data: the CDR bytes.
        """
        seq = self._seq[channel_id] = self._seq[channel_id] + 1
        offset = len(self._chunk)
        self._chunk += _MSG_HEAD.pack(
            OP_MESSAGE, _MSG_FIXED + len(data), channel_id, seq & 0xFFFFFFFF, log_time_ns, log_time_ns
        )
        self._chunk += data
        self._index.setdefault(channel_id, []).append((log_time_ns, offset))
        self._chunk_start = min(self._chunk_start, log_time_ns)
        self._chunk_end = max(self._chunk_end, log_time_ns)

    def flush(self) -> int:
        """Write the pending chunk and its message indexes (if any); returns its message count."""
        if not self._chunk:
            return 0
        records = bytes(self._chunk)
        head = struct.pack("<QQQI", self._chunk_start, self._chunk_end, len(records), zlib.crc32(records))
        chunk = _record(OP_CHUNK, head + _str("") + struct.pack("<Q", len(records)) + records)
        chunk_offset = self._offset
        index_offsets: dict[int, int] = {}
        indexes = bytearray()
        for cid, entries in self._index.items():
            index_offsets[cid] = chunk_offset + len(chunk) + len(indexes)
            body = b"".join(struct.pack("<QQ", t, o) for t, o in entries)
            indexes += _record(OP_MESSAGE_INDEX, struct.pack("<HI", cid, len(body)) + body)
        counts = {cid: len(entries) for cid, entries in self._index.items()}
        self._emit(chunk + indexes)
        if self.fsync and self._fd is not None:
            os.fsync(self._fd.fileno())
        self.contents.chunks.append(
            ChunkStats(
                self._chunk_start,
                self._chunk_end,
                chunk_offset,
                len(chunk),
                index_offsets,
                len(indexes),
                len(records),
                counts,
            )
        )
        self._chunk = bytearray()
        self._index = {}
        self._chunk_start, self._chunk_end = 2**63 - 1, 0
        return sum(counts.values())

    def close(self, rosbag2_metadata: str | None = None) -> None:
        """Flush, write the summary and footer, close. Idempotent."""
        if self._fd is None:
            return
        self.flush()
        self._emit(summary_bytes(self.contents, self._offset, rosbag2_metadata))
        if self.fsync:
            os.fsync(self._fd.fileno())
        self._fd.close()
        self._fd = None

    def abort(self) -> None:
        """Close without flushing or writing the summary (what a crash leaves). Idempotent."""
        if self._fd is not None:
            self._fd.close()
            self._fd = None


# --- recovery ------------------------------------------------------------------------


class McapRecovery(NamedTuple):
    """What :func:`recover_mcap` found and did.

    Attributes:
        contents: schemas, channels and complete chunks.
        was_complete: the file already had its summary and footer.
        dropped_bytes: bytes of torn records cut off the end.
    """

    contents: McapContents
    was_complete: bool
    dropped_bytes: int


def _read_str(buf: memoryview, pos: int) -> tuple[str, int]:
    (n,) = struct.unpack_from("<I", buf, pos)
    return bytes(buf[pos + 4 : pos + 4 + n]).decode(), pos + 4 + n


def _read_map(buf: memoryview, pos: int) -> tuple[dict[str, str], int]:
    (n,) = struct.unpack_from("<I", buf, pos)
    end = pos + 4 + n
    pos += 4
    out: dict[str, str] = {}
    while pos < end:
        key, pos = _read_str(buf, pos)
        out[key], pos = _read_str(buf, pos)
    return out, end


def _parse_schema(body: memoryview) -> Schema:
    (sid,) = struct.unpack_from("<H", body, 0)
    name, pos = _read_str(body, 2)
    encoding, pos = _read_str(body, pos)
    (n,) = struct.unpack_from("<I", body, pos)
    return Schema(sid, name, encoding, bytes(body[pos + 4 : pos + 4 + n]))


def _parse_channel(body: memoryview) -> Channel:
    cid, sid = struct.unpack_from("<HH", body, 0)
    topic, pos = _read_str(body, 4)
    encoding, pos = _read_str(body, pos)
    metadata, _ = _read_map(body, pos)
    return Channel(cid, sid, topic, encoding, metadata)


def _parse_chunk(body: memoryview, offset: int, length: int, contents: McapContents) -> ChunkStats:
    start, end, usize, crc = struct.unpack_from("<QQQI", body, 0)
    compression, pos = _read_str(body, 28)
    if compression:
        raise McapFormatError(f"compressed chunks ({compression}) are not supported")
    (n,) = struct.unpack_from("<Q", body, pos)
    records = body[pos + 8 : pos + 8 + n]
    if len(records) != n or n != usize or (crc and zlib.crc32(records) != crc):
        raise McapFormatError(f"chunk at {offset} is corrupt")
    counts: dict[int, int] = {}
    times: list[int] = []
    rpos = 0
    while rpos < n:
        op, rlen = _REC.unpack_from(records, rpos)
        rbody = records[rpos + 9 : rpos + 9 + rlen]
        if op == OP_MESSAGE:
            (cid,) = struct.unpack_from("<H", rbody, 0)
            (t,) = struct.unpack_from("<Q", rbody, 6)
            counts[cid] = counts.get(cid, 0) + 1
            times.append(t)
        elif op == OP_SCHEMA:
            schema = _parse_schema(rbody)
            contents.schemas[schema.id] = schema
        elif op == OP_CHANNEL:
            channel = _parse_channel(rbody)
            contents.channels[channel.id] = channel
        rpos += 9 + rlen
    return ChunkStats(start, end, offset, length, {}, 0, n, counts)


def _message_index_bytes(body: memoryview, chunk: ChunkStats, at: int) -> bytes:
    """Message-index records for ``chunk`` (from its records ``body``) written at offset ``at``."""
    _s, _e, _u, _c = struct.unpack_from("<QQQI", body, 0)
    _comp, pos = _read_str(body, 28)
    (n,) = struct.unpack_from("<Q", body, pos)
    records = body[pos + 8 : pos + 8 + n]
    entries: dict[int, list[tuple[int, int]]] = {}
    rpos = 0
    while rpos < n:
        op, rlen = _REC.unpack_from(records, rpos)
        if op == OP_MESSAGE:
            cid, _seq, t = struct.unpack_from("<HIQ", records, rpos + 9)
            entries.setdefault(cid, []).append((t, rpos))
        rpos += 9 + rlen
    out = bytearray()
    chunk.index_offsets = {}
    for cid, items in entries.items():
        chunk.index_offsets[cid] = at + len(out)
        blob = b"".join(struct.pack("<QQ", t, o) for t, o in items)
        out += _record(OP_MESSAGE_INDEX, struct.pack("<HI", cid, len(blob)) + blob)
    chunk.index_length = len(out)
    return bytes(out)


def scan_mcap(data: bytes | memoryview) -> tuple[McapContents, int, bool, int | None]:
    """Scan an MCAP file's data section.

    Returns:
        (contents, good_end, complete, last_chunk_unindexed): the complete records
        found, the offset just past the last record kept, whether a data-end record
        was reached, and the offset of the last chunk if its message indexes are
        missing or torn (else None).

    Raises:
        McapFormatError: no MCAP magic or header, or not the ros2 profile.
    """
    buf = memoryview(data)
    if bytes(buf[:8]) != MAGIC or len(buf) < 17 or buf[8] != OP_HEADER:
        raise McapFormatError("not an MCAP file (bad magic or header)")
    (hlen,) = struct.unpack_from("<Q", buf, 9)
    header = buf[17 : 17 + hlen]
    if len(header) < hlen:
        raise McapFormatError("MCAP header is torn")
    profile, _ = _read_str(header, 0)
    if profile != PROFILE:
        raise McapFormatError(f"MCAP profile is {profile!r}, not {PROFILE!r}")
    contents = McapContents()
    pos = good_end = 17 + hlen
    complete = False
    size = len(buf)
    while pos + 9 <= size:
        op, length = _REC.unpack_from(buf, pos)
        end = pos + 9 + length
        if end > size:
            break
        body = buf[pos + 9 : end]
        try:
            if op == OP_CHUNK:
                contents.chunks.append(_parse_chunk(body, pos, end - pos, contents))
            elif op == OP_MESSAGE_INDEX and contents.chunks:
                (cid,) = struct.unpack_from("<H", body, 0)
                last = contents.chunks[-1]
                last.index_offsets[cid] = pos
                last.index_length = end - (last.offset + last.length)
            elif op == OP_SCHEMA:
                schema = _parse_schema(body)
                contents.schemas[schema.id] = schema
            elif op == OP_CHANNEL:
                channel = _parse_channel(body)
                contents.channels[channel.id] = channel
            elif op == OP_DATA_END:
                complete = True
                good_end = pos
                break
        except (struct.error, UnicodeDecodeError, McapFormatError):
            break
        good_end = pos = end
    unindexed: int | None = None
    if contents.chunks:
        last = contents.chunks[-1]
        if set(last.index_offsets) != {c for c, n in last.counts.items() if n}:
            unindexed = last.offset
    return contents, good_end, complete, unindexed


def recover_mcap(
    path: Path, metadata_for: Callable[[McapContents], str] | None = None, *, dry_run: bool = False
) -> McapRecovery:
    """Make an MCAP file that a writer did not close readable again.

    Keeps every complete chunk, cuts a torn trailing record, rebuilds a missing message
    index of the last chunk and appends data-end, summary and footer. A file that is
    already complete is left as it is.

    Args:
        path: the ``.mcap`` file.
        metadata_for: makes the ``rosbag2`` metadata record's YAML text from what was found.
        dry_run: only scan, do not change the file.

    Returns:
        What was found and done.

    Raises:
        McapFormatError: not an MCAP file of the ros2 profile.
        BagError: the file cannot be read or written.
    """
    try:
        data = Path(path).read_bytes()
    except OSError as err:
        raise BagError(f"cannot read {path}: {err}") from err
    contents, good_end, complete, unindexed = scan_mcap(data)
    if complete:
        return McapRecovery(contents, True, 0)
    tail = b""
    if unindexed is not None:
        last = contents.chunks[-1]
        good_end = last.offset + last.length
        (blen,) = struct.unpack_from("<Q", data, last.offset + 1)
        body = memoryview(data)[last.offset + 9 : last.offset + 9 + blen]
        tail = _message_index_bytes(body, last, good_end)
    dropped = len(data) - good_end
    if not dry_run:
        try:
            with open(path, "r+b") as fd:
                fd.truncate(good_end)
                fd.seek(good_end)
                fd.write(tail)
                text = metadata_for(contents) if metadata_for is not None else None
                fd.write(summary_bytes(contents, good_end + len(tail), text))
                fd.flush()
                os.fsync(fd.fileno())
        except OSError as err:
            raise BagError(f"cannot rewrite {path}: {err}") from err
    return McapRecovery(contents, False, dropped)
