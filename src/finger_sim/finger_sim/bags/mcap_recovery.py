"""Scan and repair MCAP files whose writer died (pure: no rclpy).

:func:`scan_mcap` walks the records of a file (decompressing zstd and lz4 chunks,
checking their CRCs) and stops at the first record it cannot read, telling a torn tail
(a record cut off by the end of the file, or a zero-filled tail) from a record that is
complete but unreadable. :func:`recover_mcap` never shortens a file: a complete file is
left as it is; an unreadable record (corrupt chunk, unknown compression) is refused with
the reason; a torn file is copied, every complete record kept, with the official
Writer into ``<file>.reindex.tmp`` beside it, and the copy replaces the original only
when the official reader counts at least as many messages in it as the scan found in
the original.
"""

from __future__ import annotations

import os
import struct
import sys
import zlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO, NamedTuple

import lz4.frame
import mcap
import zstandard
from mcap.reader import make_reader
from mcap.writer import Writer

from finger_sim.bags.mcap_file import (
    MAGIC,
    OP_ATTACHMENT,
    OP_CHANNEL,
    OP_CHUNK,
    OP_DATA_END,
    OP_FOOTER,
    OP_HEADER,
    OP_MESSAGE,
    OP_METADATA,
    OP_SCHEMA,
    PROFILE,
    ROSBAG2_METADATA,
    McapCompression,
    McapFormatError,
)
from finger_sim.errors import BagError

_REC = struct.Struct("<BQ")
_FOOTER_LEN = 9 + 8 + 8 + 4  # record head, summary start, summary offset start, CRC [bytes]
_UNBOUNDED = sys.maxsize  # the Writer's own chunk_size: it never ends a chunk by itself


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


@dataclass
class ChunkStats:
    """One complete chunk: where it is and what it holds.

    Attributes:
        start_ns, end_ns: earliest and latest message log time in the chunk (ns).
        offset, length: where the chunk record starts in the file and its size (bytes).
        compression: its compression.
        counts: channel id -> messages in the chunk.
    """

    start_ns: int
    end_ns: int
    offset: int
    length: int
    compression: McapCompression
    counts: dict[int, int]


@dataclass
class McapContents:
    """Schemas, channels, chunks and other records found in a file's data section."""

    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    chunks: list[ChunkStats] = field(default_factory=list)
    loose_counts: dict[int, int] = field(default_factory=dict)  # messages outside chunks
    loose_times: tuple[int, int] = (2**63 - 1, 0)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    attachments: int = 0

    def channel_counts(self) -> dict[int, int]:
        """Channel id -> messages over all chunks (and outside them)."""
        out: dict[int, int] = dict.fromkeys(self.channels, 0)
        for counts in [*(c.counts for c in self.chunks), self.loose_counts]:
            for cid, n in counts.items():
                out[cid] = out.get(cid, 0) + n
        return out

    @property
    def messages(self) -> int:
        """Messages found."""
        return sum(self.channel_counts().values())

    def time_range(self) -> tuple[int, int]:
        """(first, last) message log time in ns; (0, 0) without messages."""
        spans = [(c.start_ns, c.end_ns) for c in self.chunks if sum(c.counts.values())]
        if sum(self.loose_counts.values()):
            spans.append(self.loose_times)
        if not spans:
            return 0, 0
        return min(s for s, _ in spans), max(e for _, e in spans)


class McapScan(NamedTuple):
    """What :func:`scan_mcap` found.

    Attributes:
        contents: what the readable records hold.
        good_end: offset just past the last record read (bytes).
        complete: the data section ends with a data-end record and the file with a
            summary and footer.
        torn: the scan stopped at a record cut off by the end of the file (or a
            zero-filled tail): a crash, repairable by dropping that tail.
        problem: why a complete record could not be read (None if every complete
            record was read): the file is not repairable without losing data.
        compression: the compression of the first chunk (NONE without chunks).
    """

    contents: McapContents
    good_end: int
    complete: bool
    torn: bool
    problem: str | None
    compression: McapCompression


def _read_str(buf: memoryview, pos: int) -> tuple[str, int]:
    (n,) = struct.unpack_from("<I", buf, pos)
    if pos + 4 + n > len(buf):
        raise McapFormatError("string runs past its record")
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


def chunk_records(body: memoryview, offset: int = 0) -> tuple[McapCompression, bytes]:
    """The compression and the decompressed, CRC-checked records of a chunk record's body.

    Raises:
        McapFormatError: unknown compression, a decompression error, a size or CRC mismatch.
    """
    _start, _end, usize, crc = struct.unpack_from("<QQQI", body, 0)
    name, pos = _read_str(body, 28)
    compression = McapCompression.of_chunk(name)
    (n,) = struct.unpack_from("<Q", body, pos)
    data = body[pos + 8 : pos + 8 + n]
    if len(data) != n:
        raise McapFormatError(f"chunk at {offset} is shorter than its record says")
    try:
        if compression is McapCompression.ZSTD:
            records = zstandard.ZstdDecompressor().decompress(bytes(data), max_output_size=usize)
        elif compression is McapCompression.LZ4:
            records = lz4.frame.decompress(bytes(data))
        else:
            records = bytes(data)
    except Exception as err:  # zstandard and lz4 raise their own error types
        raise McapFormatError(f"chunk at {offset} does not decompress ({name}): {err}") from err
    if len(records) != usize:
        raise McapFormatError(f"chunk at {offset} holds {len(records)} bytes, its record says {usize}")
    if crc and zlib.crc32(records) != crc:
        raise McapFormatError(f"chunk at {offset} fails its CRC check")
    return compression, records


class _Message(NamedTuple):
    channel: int
    sequence: int
    log_ns: int
    publish_ns: int
    data: bytes


def _parse_message(body: memoryview) -> _Message:
    cid, seq, log_ns, pub_ns = struct.unpack_from("<HIQQ", body, 0)
    return _Message(cid, seq, log_ns, pub_ns, bytes(body[22:]))


def _inner_records(records: bytes) -> Iterator[tuple[int, memoryview]]:
    view = memoryview(records)
    pos = 0
    while pos < len(view):
        op, rlen = _REC.unpack_from(view, pos)
        if pos + 9 + rlen > len(view):
            raise McapFormatError("a record inside a chunk runs past the chunk")
        yield op, view[pos + 9 : pos + 9 + rlen]
        pos += 9 + rlen


def _parse_chunk(body: memoryview, offset: int, length: int, contents: McapContents) -> ChunkStats:
    start, end = struct.unpack_from("<QQ", body, 0)
    compression, records = chunk_records(body, offset)
    counts: dict[int, int] = {}
    for op, rbody in _inner_records(records):
        if op == OP_MESSAGE:
            (cid,) = struct.unpack_from("<H", rbody, 0)
            counts[cid] = counts.get(cid, 0) + 1
        elif op == OP_SCHEMA:
            schema = _parse_schema(rbody)
            contents.schemas[schema.id] = schema
        elif op == OP_CHANNEL:
            channel = _parse_channel(rbody)
            contents.channels[channel.id] = channel
    return ChunkStats(start, end, offset, length, compression, counts)


def _has_footer(buf: memoryview) -> bool:
    """The file ends with a footer record and the magic, and the footer points inside it."""
    size = len(buf)
    if size < 2 * len(MAGIC) + _FOOTER_LEN or bytes(buf[size - len(MAGIC) :]) != MAGIC:
        return False
    at = size - len(MAGIC) - _FOOTER_LEN
    op, length = _REC.unpack_from(buf, at)
    if op != OP_FOOTER or length != _FOOTER_LEN - 9:
        return False
    summary_start, offsets_start = struct.unpack_from("<QQ", buf, at + 9)
    return bool(int(summary_start) <= at and int(offsets_start) <= at)


def _header_end(buf: memoryview) -> int:
    if len(buf) < len(MAGIC) + 9 or bytes(buf[:8]) != MAGIC or buf[8] != OP_HEADER:
        raise McapFormatError("not an MCAP file (bad magic or header)")
    (hlen,) = struct.unpack_from("<Q", buf, 9)
    if 17 + hlen > len(buf):
        raise McapFormatError("MCAP header is torn")
    profile, _ = _read_str(buf[17 : 17 + hlen], 0)
    if profile != PROFILE:
        raise McapFormatError(f"MCAP profile is {profile!r}, not {PROFILE!r}")
    return 17 + int(hlen)


def _records(buf: memoryview, pos: int) -> Iterator[tuple[int, int, int, memoryview]]:
    """(offset, end, opcode, body) of the data section's records; stops at a record cut off."""
    size = len(buf)
    while pos + 9 <= size:
        op, length = _REC.unpack_from(buf, pos)
        end = pos + 9 + length
        if end > size:
            return
        yield pos, end, op, buf[pos + 9 : end]
        pos = end


def scan_mcap(data: bytes | memoryview) -> McapScan:
    """Scan an MCAP file's data section (compressed chunks are decompressed and CRC-checked).

    Raises:
        McapFormatError: no MCAP magic or header (or a torn one), or not the ros2 profile.
    """
    buf = memoryview(data)
    contents = McapContents()
    pos = good_end = _header_end(buf)
    complete = False
    problem: str | None = None
    compression: McapCompression | None = None
    for pos, end, op, body in _records(buf, good_end):
        try:
            if op == OP_CHUNK:
                chunk = _parse_chunk(body, pos, end - pos, contents)
                contents.chunks.append(chunk)
                compression = compression or chunk.compression
            elif op == OP_MESSAGE:
                msg = _parse_message(body)
                contents.loose_counts[msg.channel] = contents.loose_counts.get(msg.channel, 0) + 1
                lo, hi = contents.loose_times
                contents.loose_times = (min(lo, msg.log_ns), max(hi, msg.log_ns))
            elif op == OP_SCHEMA:
                schema = _parse_schema(body)
                contents.schemas[schema.id] = schema
            elif op == OP_CHANNEL:
                channel = _parse_channel(body)
                contents.channels[channel.id] = channel
            elif op == OP_METADATA:
                name, mpos = _read_str(body, 0)
                contents.metadata[name], _ = _read_map(body, mpos)
            elif op == OP_ATTACHMENT:
                contents.attachments += 1
            elif op == OP_DATA_END:
                complete = _has_footer(buf)
                good_end = pos
                break
            elif op == 0 and not any(buf[pos:]):
                break  # a zero-filled tail (the file system had not written the data yet)
        except (struct.error, UnicodeDecodeError, McapFormatError) as err:
            problem = f"record 0x{op:02x} at byte {pos} of {len(buf)} cannot be read: {err}"
            good_end = pos
            break
        good_end = end
    torn = not complete and problem is None and good_end < len(buf)
    return McapScan(contents, good_end, complete, torn, problem, compression or McapCompression.NONE)


# --- recovery --------------------------------------------------------------------------


class McapRecovery(NamedTuple):
    """What :func:`recover_mcap` found and did.

    Attributes:
        contents: schemas, channels and complete chunks of the original.
        was_complete: the file already had its summary and footer (left as it was).
        dropped_bytes: bytes of the torn tail not carried into the repaired file.
        messages: messages in the file now (the repaired copy's count, read back with
            the official reader; the scan's count if nothing was written).
    """

    contents: McapContents
    was_complete: bool
    dropped_bytes: int
    messages: int


def count_messages(path: Path) -> int:
    """Messages the official ``mcap`` reader finds in a complete file (each one read).

    Raises:
        McapFormatError: the reader fails on the file.
    """
    try:
        with open(path, "rb") as fd:
            return sum(1 for _ in make_reader(fd).iter_messages())
    except Exception as err:  # the mcap reader raises several error types
        raise McapFormatError(f"the mcap reader cannot read {path}: {err}") from err


def _copy(buf: memoryview, scan: McapScan, out: BinaryIO, metadata: str | None) -> None:
    """Write every record the scan read into ``out`` with the official Writer (same chunks)."""
    writer = Writer(out, chunk_size=_UNBOUNDED, compression=scan.compression.writer_type)
    writer.start(profile=PROFILE, library=f"finger_sim reindex (mcap-python {mcap.__version__})")
    schema_ids: dict[int, int] = {}
    channel_ids: dict[int, int] = {}

    def schema(s: Schema) -> None:
        if s.id not in schema_ids:
            schema_ids[s.id] = int(writer.register_schema(s.name, s.encoding, s.data))

    def channel(c: Channel) -> None:
        if c.id not in channel_ids:
            sid = c.schema_id
            if sid and sid not in schema_ids and sid in scan.contents.schemas:
                schema(scan.contents.schemas[sid])
            new_sid = schema_ids.get(sid, 0)
            channel_ids[c.id] = int(writer.register_channel(c.topic, c.message_encoding, new_sid, c.metadata))

    def message(m: _Message) -> None:
        if m.channel not in channel_ids:
            if m.channel not in scan.contents.channels:
                raise McapFormatError(f"a message refers to channel {m.channel}, which the file lacks")
            channel(scan.contents.channels[m.channel])
        writer.add_message(channel_ids[m.channel], m.log_ns, m.data, m.publish_ns, m.sequence)

    def inner(op: int, body: memoryview) -> None:
        if op == OP_SCHEMA:
            schema(_parse_schema(body))
        elif op == OP_CHANNEL:
            channel(_parse_channel(body))
        elif op == OP_MESSAGE:
            message(_parse_message(body))

    for pos, _end, op, body in _records(buf, _header_end(buf)):
        if pos >= scan.good_end:
            break
        if op == OP_CHUNK:
            _comp, records = chunk_records(body, pos)
            for iop, ibody in _inner_records(records):
                inner(iop, ibody)
            writer.flush()  # the same chunk boundaries as the original
        elif op in {OP_SCHEMA, OP_CHANNEL, OP_MESSAGE}:
            inner(op, body)
        elif op == OP_METADATA:
            name, mpos = _read_str(body, 0)
            if name != ROSBAG2_METADATA:
                writer.add_metadata(name, _read_map(body, mpos)[0])
        elif op == OP_ATTACHMENT:
            log_ns, create_ns = struct.unpack_from("<QQ", body, 0)
            name, apos = _read_str(body, 16)
            media, apos = _read_str(body, apos)
            (n,) = struct.unpack_from("<Q", body, apos)
            writer.add_attachment(create_ns, log_ns, name, media, bytes(body[apos + 8 : apos + 8 + n]))
    for s in scan.contents.schemas.values():
        schema(s)
    for c in scan.contents.channels.values():
        channel(c)
    if metadata is not None:
        writer.add_metadata(ROSBAG2_METADATA, {"serialized_metadata": metadata})
    writer.finish()


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def recover_mcap(
    path: Path, metadata_for: Callable[[McapContents], str] | None = None, *, dry_run: bool = False
) -> McapRecovery:
    """Make an MCAP file that a writer did not close readable again, never losing a message.

    A complete file is left as it is. A torn one (its writer killed) is copied with every
    complete record into ``<file>.reindex.tmp`` beside it, with a fresh summary and the
    ``rosbag2`` metadata record; the copy replaces the original only if the official
    reader counts at least as many messages in it as the scan found in the original.

    Args:
        path: the ``.mcap`` file.
        metadata_for: makes the ``rosbag2`` metadata record's YAML text from what was found.
        dry_run: only scan, do not change the file.

    Returns:
        What was found and done.

    Raises:
        McapFormatError: not an MCAP file of the ros2 profile, or a complete record that
            cannot be read (the file is left unchanged; the message says which and why).
        BagError: the file cannot be read or written, or the copy came out short (the
            original is kept).
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as err:
        raise BagError(f"cannot read {path}: {err}") from err
    scan = scan_mcap(data)
    found = scan.contents.messages
    if scan.complete:
        return McapRecovery(scan.contents, True, 0, found)
    if scan.problem is not None:
        raise McapFormatError(f"{path}: {scan.problem}; not repairing it without losing data, left unchanged")
    dropped = len(data) - scan.good_end
    if dry_run:
        return McapRecovery(scan.contents, False, dropped, found)
    tmp = path.with_name(path.name + ".reindex.tmp")
    try:
        with open(tmp, "wb") as out:
            text = metadata_for(scan.contents) if metadata_for is not None else None
            _copy(memoryview(data), scan, out, text)
            out.flush()
            os.fsync(out.fileno())
        copied = count_messages(tmp)
        if copied < found:
            raise BagError(
                f"{path}: the repaired copy holds {copied} messages, the original {found}; original kept"
            )
        tmp.replace(path)
        _fsync_dir(path.parent)
    except OSError as err:
        raise BagError(f"cannot repair {path}: {err}") from err
    finally:
        tmp.unlink(missing_ok=True)
    return McapRecovery(scan.contents, False, dropped, copied)



def is_unstarted(path: Path) -> bool:
    """True for an MCAP file its writer did not get to write a message into: shorter than
    its header (0 bytes, a torn header) or, unfinished, with no complete message (killed
    right after a split). Such a file holds nothing to recover.

    Raises:
        McapFormatError: a file that starts like no MCAP file, or one with an unreadable record.
        BagError: the file cannot be read.
    """
    try:
        data = Path(path).read_bytes()
    except OSError as err:
        raise BagError(f"cannot read {path}: {err}") from err
    if len(data) < len(MAGIC) + 9 or (data[:8] == MAGIC and 17 + _header_length(data) > len(data)):
        if not MAGIC.startswith(data[: len(MAGIC)]):
            raise McapFormatError(f"{path} is not an MCAP file (bad magic)")
        return True
    buf = memoryview(data)
    for _pos, _end, op, body in _records(buf, _header_end(buf)):
        if op == OP_MESSAGE:
            return False
        if op == OP_CHUNK:
            try:
                if any(iop == OP_MESSAGE for iop, _ in _inner_records(chunk_records(body)[1])):
                    return False
            except (struct.error, McapFormatError):
                return False  # not empty: recover_mcap reports what is wrong with it
        if op == OP_DATA_END:
            return False  # a complete file, even without messages, is kept
    return True


def _header_length(data: bytes) -> int:
    return int(struct.unpack_from("<Q", data, 9)[0]) if len(data) >= 17 else 0
