"""MCAP files of a bag, written with the official ``mcap`` Writer (pure: no rclpy).

:class:`McapFile` drives :class:`mcap.writer.Writer` (``ros2`` profile; schemas and
channels as rosbag2's MCAP plugin stores them) so that ``ros2 bag``, Foxglove,
PlotJuggler, rosbags' reader and the ``mcap`` readers read the files. The bag writer
keeps its own flush policy: the Writer never ends a chunk by itself (its ``chunk_size``
is unbounded); :meth:`McapFile.flush` ends the chunk with the Writer's public
``flush()`` (chunk, message indexes, stream flush) and, with ``fsync``, fsyncs the
file. Chunks are stored uncompressed, or zstd / lz4 compressed (``compression``).
A SIGKILL therefore loses only the chunk in memory; a power loss only what the OS had
not yet written (nothing flushed, with ``fsync``). Recovery of a file whose writer
died is :mod:`finger_sim.bags.mcap_recovery`.
"""

from __future__ import annotations

import enum
import os
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import BinaryIO

import mcap
from mcap.writer import CompressionType, Writer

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
OP_ATTACHMENT = 0x09
OP_METADATA = 0x0C
OP_DATA_END = 0x0F

_MSG_OVERHEAD = 9 + 2 + 4 + 8 + 8  # record head, channel, sequence, log and publish time [bytes]
_UNBOUNDED = sys.maxsize  # the Writer's own chunk_size: it never ends a chunk by itself
ROSBAG2_METADATA = "rosbag2"


class McapFormatError(BagError, ValueError):
    """An MCAP file is not one this module can read or recover."""


class McapCompression(enum.Enum):
    """Chunk compression of the MCAP files a bag writer makes (``compression`` parameter)."""

    NONE = "none"
    ZSTD = "zstd"
    LZ4 = "lz4"

    @classmethod
    def parse(cls, text: str) -> McapCompression:
        """``'none'`` (or ``''``), ``'zstd'`` or ``'lz4'``, case-insensitive.

        Raises:
            BagError: any other name.
        """
        try:
            return cls(text.strip().lower() or "none")
        except ValueError as err:
            raise BagError(f"unknown compression {text!r}: use 'none', 'zstd' or 'lz4'") from err

    @property
    def writer_type(self) -> CompressionType:
        """The ``mcap`` Writer's compression value."""
        return {
            McapCompression.NONE: CompressionType.NONE,
            McapCompression.ZSTD: CompressionType.ZSTD,
            McapCompression.LZ4: CompressionType.LZ4,
        }[self]

    @classmethod
    def of_chunk(cls, name: str) -> McapCompression:
        """The value of a chunk record's ``compression`` field (``''`` is none).

        Raises:
            McapFormatError: a compression this module cannot read.
        """
        try:
            return cls(name or "none")
        except ValueError as err:
            raise McapFormatError(f"chunk compression {name!r} is not supported") from err


class McapFile:
    """Writes one MCAP file of a rosbag2 bag with the official ``mcap`` Writer.

    Args:
        path: the file to create (must not exist).
        fsync: ``fsync`` the file after every chunk (survives power loss, costs I/O).
        compression: chunk compression.

    Raises:
        BagError: the file exists or cannot be created.
    """

    def __init__(
        self, path: Path, *, fsync: bool = False, compression: McapCompression = McapCompression.NONE
    ) -> None:
        self.path = Path(path)
        try:
            self._fd: BinaryIO | None = open(self.path, "xb")  # noqa: SIM115
        except OSError as err:
            raise BagError(f"cannot create {self.path}: {err}") from err
        self.fsync = fsync
        self.compression = compression
        self._writer = Writer(self._fd, chunk_size=_UNBOUNDED, compression=compression.writer_type)
        self._writer.start(profile=PROFILE, library=f"finger_sim (mcap-python {mcap.__version__})")
        self._channels: dict[int, int] = {}  # our channel id -> the Writer's
        self._seq: dict[int, int] = {}
        self._pending_bytes = 0
        self._pending_messages = 0

    @property
    def size(self) -> int:
        """Bytes written plus the pending chunk (uncompressed) [bytes]."""
        return (self._fd.tell() if self._fd is not None else 0) + self._pending_bytes

    @property
    def pending_bytes(self) -> int:
        """Bytes of messages not yet written to the file."""
        return self._pending_bytes

    def _require(self) -> Writer:
        if self._fd is None:
            raise BagError(f"{self.path} is closed")
        return self._writer

    def add_schema(self, name: str, encoding: str, data: bytes) -> int:
        """Register a schema; returns its id."""
        return int(self._require().register_schema(name, encoding, data))

    def add_channel(
        self, channel_id: int, schema_id: int, topic: str, encoding: str, metadata: Mapping[str, str]
    ) -> None:
        """Register the channel that :meth:`write` calls ``channel_id``."""
        self._channels[channel_id] = int(
            self._require().register_channel(topic, encoding, schema_id, dict(metadata))
        )
        self._seq[channel_id] = 0

    def write(self, channel_id: int, log_time_ns: int, data: bytes | memoryview) -> None:
        """Append one serialized message to the pending chunk.

        Args:
            channel_id: a channel added with :meth:`add_channel`.
            log_time_ns: receive time, ns since the epoch (also the publish time).
            data: the CDR bytes.
        """
        seq = self._seq[channel_id] = (self._seq[channel_id] + 1) & 0xFFFFFFFF
        blob = bytes(data)
        self._require().add_message(self._channels[channel_id], log_time_ns, blob, log_time_ns, seq)
        self._pending_bytes += len(blob) + _MSG_OVERHEAD
        self._pending_messages += 1

    def flush(self) -> int:
        """End the pending chunk (the Writer's ``flush()``), fsync if asked; returns its messages."""
        n = self._pending_messages
        if not n or self._fd is None:
            return 0
        self._writer.flush()
        if self.fsync:
            os.fsync(self._fd.fileno())
        self._pending_bytes = self._pending_messages = 0
        return n

    def close(self, rosbag2_metadata: str | None = None) -> None:
        """Flush, add the ``rosbag2`` metadata record, write the summary and footer, close. Idempotent."""
        if self._fd is None:
            return
        self.flush()
        if rosbag2_metadata is not None:
            self._writer.add_metadata(ROSBAG2_METADATA, {"serialized_metadata": rosbag2_metadata})
        self._writer.finish()
        self._fd.flush()
        if self.fsync:
            os.fsync(self._fd.fileno())
        self._fd.close()
        self._fd = None

    def abort(self) -> None:
        """Close without the pending chunk or the summary (what a crash leaves). Idempotent."""
        if self._fd is not None:
            self._fd.close()  # the pending chunk lives in the Writer, not in the file buffer
            self._fd = None
