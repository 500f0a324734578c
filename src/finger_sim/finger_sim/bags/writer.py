"""Write rosbag2 bags (MCAP or sqlite3), split by size or duration, crash-tolerant (pure).

A bag is a folder ``<name>/`` holding ``<name>_0.mcap`` (or ``.db3``), ``<name>_1...``
after splits, and ``metadata.yaml`` (rosbag2 format version 9), written at every split
and at close. The MCAP files are written by the official ``mcap`` Writer
(:mod:`finger_sim.bags.mcap_file`), the sqlite3 files by :mod:`finger_sim.bags.sqlite_file`;
messages are held in memory until ``chunk_size`` bytes are pending or ``flush_interval``
seconds have passed, then written out (an MCAP chunk, ended with the Writer's
``flush()``, or one sqlite3 transaction). What a SIGKILL loses is what was pending: at
most ``max(chunk_size bytes, flush_interval s)`` of messages. ``finger-bag reindex``
(:mod:`finger_sim.bags.reindex`) rebuilds the rest.

Readable by rosbags (:class:`rosbags.rosbag2.Reader`), the ``mcap`` library, and the
rosbag2 tools. Example::

    with BagWriter(path, WriterSettings()) as bag:
        tid = bag.add_topic(TopicSpec("/joint_states", resolver.resolve("sensor_msgs/msg/JointState"),
                                      (make_qos(reliable=False, depth=5),)))
        bag.write(tid, time.time_ns(), cdr_bytes)
"""

from __future__ import annotations

import enum
import time
from dataclasses import dataclass, field
from io import StringIO
from pathlib import Path
from types import TracebackType
from typing import Any, NamedTuple, Protocol

from rosbags.interfaces import Qos
from rosbags.rosbag2.metadata import dump_qos_v9
from ruamel.yaml import YAML

from finger_sim.bags.mcap_file import McapCompression, McapFile
from finger_sim.bags.msgtypes import DEFINITION_ENCODING, SERIALIZATION_FORMAT, TypeInfo, qos_to_yaml
from finger_sim.bags.sqlite_file import Sqlite3File
from finger_sim.errors import BagError

BAG_VERSION = 9


class StorageId(enum.Enum):
    """A rosbag2 storage plugin: its ``storage_identifier`` and the file extension."""

    MCAP = "mcap"
    SQLITE3 = "sqlite3"

    @property
    def extension(self) -> str:
        """``.mcap`` or ``.db3``."""
        return ".mcap" if self is StorageId.MCAP else ".db3"

    @classmethod
    def parse(cls, text: str) -> StorageId:
        """``'mcap'`` or ``'sqlite3'`` (case-insensitive).

        Raises:
            BagError: any other name.
        """
        try:
            return cls(text.strip().lower())
        except ValueError as err:
            raise BagError(f"unknown storage {text!r}: use 'mcap' or 'sqlite3'") from err

    @property
    def min_split_size(self) -> int:
        """The smallest ``max_bagfile_size`` accepted [bytes] (see :data:`MIN_SPLIT_SIZE`)."""
        return MIN_SPLIT_SIZE[self]


MIN_SPLIT_SIZE = {StorageId.SQLITE3: 86_016, StorageId.MCAP: 65_536}
"""Smallest ``max_bagfile_size`` per storage [bytes]. sqlite3: rosbag2 Jazzy's bound (its
sqlite3 plugin refuses less; an empty ``.db3`` with the stack's twelve topics is 40 KiB, so
a smaller limit splits after every message). MCAP: 64 KiB, four times the fixed part of a
file with the stack's twelve topics (header, schemas, channels, summary and footer:
15.5 KiB), so that a file holds messages and not mostly its own overhead."""


@dataclass(frozen=True)
class WriterSettings:
    """How a bag is written.

    Attributes:
        storage: MCAP (default) or sqlite3.
        max_bagfile_size: split when a file reaches this many bytes; 0: never.
        max_bagfile_duration: split when a file spans this many seconds of receive
            time; 0: never.
        chunk_size: write out pending messages when this many bytes are pending
            (bytes; the MCAP chunk size, or the sqlite3 transaction size).
        flush_interval: write out pending messages at least this often (s); this
            bounds what a SIGKILL loses in time.
        fsync: ``fsync`` after every write-out (survives power loss; costs I/O).
        compression: MCAP chunk compression (none, zstd, lz4); sqlite3 takes only none.

    Raises:
        BagError: a negative limit, a split size below :data:`MIN_SPLIT_SIZE`, a
            non-positive chunk size or interval, compression with sqlite3.
    """

    storage: StorageId = StorageId.MCAP
    max_bagfile_size: int = 0
    max_bagfile_duration: float = 0.0
    chunk_size: int = 262_144
    flush_interval: float = 0.5
    fsync: bool = False
    compression: McapCompression = McapCompression.NONE

    def __post_init__(self) -> None:
        if self.max_bagfile_size < 0 or self.max_bagfile_duration < 0:
            raise BagError("split limits must be >= 0")
        minimum = self.storage.min_split_size
        if 0 < self.max_bagfile_size < minimum:
            raise BagError(
                f"max_bagfile_size {self.max_bagfile_size} B is below what one {self.storage.value} "
                f"file needs: use 0 (no split) or at least {minimum} B"
            )
        if self.storage is StorageId.SQLITE3 and self.compression is not McapCompression.NONE:
            raise BagError(f"compression {self.compression.value!r} is for MCAP only; sqlite3 takes 'none'")
        if self.chunk_size < 1 or self.flush_interval <= 0:
            raise BagError("chunk_size must be >= 1 byte and flush_interval > 0 s")


class TopicSpec(NamedTuple):
    """One topic of a bag: its name, type and the QoS profiles its publishers offered."""

    name: str
    type: TypeInfo
    qos: tuple[Qos, ...] = ()


@dataclass
class FileStat:
    """One storage file of a bag: name, time span (ns) and message count."""

    path: str
    start_ns: int = 2**63 - 1
    end_ns: int = 0
    count: int = 0

    def add(self, t_ns: int) -> None:
        """Account one message received at ``t_ns``."""
        self.start_ns = min(self.start_ns, t_ns)
        self.end_ns = max(self.end_ns, t_ns)
        self.count += 1


@dataclass
class TopicStat:
    """One topic's metadata and message count over the whole bag."""

    spec: TopicSpec
    count: int = 0


def _time_span(files: list[FileStat]) -> tuple[int, int]:
    used = [f for f in files if f.count]
    if not used:
        return 0, 0
    start = min(f.start_ns for f in used)
    return start, max(f.end_ns for f in used) - start


def bag_metadata(storage: StorageId, files: list[FileStat], topics: list[TopicStat]) -> dict[str, Any]:
    """The ``rosbag2_bagfile_information`` mapping (format version 9).

    Args:
        storage: the storage plugin.
        files: the storage files in order.
        topics: every topic with its count over all files.
    """
    start, duration = _time_span(files)
    return {
        "version": BAG_VERSION,
        "storage_identifier": storage.value,
        "duration": {"nanoseconds": duration},
        "starting_time": {"nanoseconds_since_epoch": start},
        "message_count": sum(f.count for f in files),
        "topics_with_message_count": [
            {
                "topic_metadata": {
                    "name": t.spec.name,
                    "type": t.spec.type.msgtype,
                    "serialization_format": SERIALIZATION_FORMAT,
                    "offered_qos_profiles": dump_qos_v9(list(t.spec.qos)),
                    "type_description_hash": t.spec.type.rihs01,
                },
                "message_count": t.count,
            }
            for t in topics
        ],
        "compression_format": "",
        "compression_mode": "",
        "relative_file_paths": [f.path for f in files],
        "files": [
            {
                "path": f.path,
                "starting_time": {"nanoseconds_since_epoch": f.start_ns if f.count else 0},
                "duration": {"nanoseconds": (f.end_ns - f.start_ns) if f.count else 0},
                "message_count": f.count,
            }
            for f in files
        ],
        "custom_data": None,
        "ros_distro": "jazzy",
    }


def dump_yaml(data: Any) -> str:
    """YAML text as rosbag2 writes it (block style)."""
    stream = StringIO()
    yaml = YAML(typ="safe")
    yaml.default_flow_style = False
    yaml.dump(data, stream)
    return stream.getvalue()


def write_metadata_yaml(bag_dir: Path, info: dict[str, Any]) -> Path:
    """Write ``metadata.yaml`` atomically (temporary file, then rename).

    Raises:
        BagError: the file cannot be written.
    """
    path = Path(bag_dir) / "metadata.yaml"
    tmp = path.with_suffix(".yaml.tmp")
    try:
        tmp.write_text(dump_yaml({"rosbag2_bagfile_information": info}), encoding="utf-8")
        tmp.replace(path)
    except OSError as err:
        raise BagError(f"cannot write {path}: {err}") from err
    return path


class _Storage(Protocol):
    size: int

    @property
    def pending_bytes(self) -> int: ...

    def write(self, topic_id: int, timestamp_ns: int, data: bytes | memoryview) -> None: ...

    def flush(self) -> int: ...

    def close(self, rosbag2_metadata: str | None = None) -> None: ...

    def abort(self) -> None: ...


class _McapStorage:
    """Adapter of :class:`McapFile` to the storage protocol (one schema per type)."""

    def __init__(self, path: Path, fsync: bool, compression: McapCompression) -> None:
        self.file = McapFile(path, fsync=fsync, compression=compression)
        self._schemas: dict[str, int] = {}

    @property
    def size(self) -> int:
        return self.file.size

    @property
    def pending_bytes(self) -> int:
        return self.file.pending_bytes

    def add_topic(self, topic_id: int, spec: TopicSpec) -> None:
        sid = self._schemas.get(spec.type.msgtype)
        if sid is None:
            sid = self._schemas[spec.type.msgtype] = self.file.add_schema(
                spec.type.msgtype, DEFINITION_ENCODING, spec.type.msgdef.encode()
            )
        metadata = {"offered_qos_profiles": qos_to_yaml(spec.qos), "topic_type_hash": spec.type.rihs01}
        self.file.add_channel(topic_id, sid, spec.name, SERIALIZATION_FORMAT, metadata)

    def write(self, topic_id: int, timestamp_ns: int, data: bytes | memoryview) -> None:
        self.file.write(topic_id, timestamp_ns, data)

    def flush(self) -> int:
        return self.file.flush()

    def close(self, rosbag2_metadata: str | None = None) -> None:
        self.file.close(rosbag2_metadata)

    def abort(self) -> None:
        self.file.abort()


class _SqliteStorage:
    """Adapter of :class:`Sqlite3File` to the storage protocol (definitions per type)."""

    def __init__(self, path: Path, fsync: bool) -> None:
        self.file = Sqlite3File(path, fsync=fsync)
        self._types: set[str] = set()

    @property
    def size(self) -> int:
        return self.file.size

    @property
    def pending_bytes(self) -> int:
        return self.file.pending_bytes

    def add_topic(self, topic_id: int, spec: TopicSpec) -> None:
        if spec.type.msgtype not in self._types:
            self._types.add(spec.type.msgtype)
            self.file.add_definition(
                spec.type.msgtype, DEFINITION_ENCODING, spec.type.msgdef, spec.type.rihs01
            )
        self.file.add_topic(topic_id, spec.name, spec.type.msgtype, qos_to_yaml(spec.qos), spec.type.rihs01)

    def write(self, topic_id: int, timestamp_ns: int, data: bytes | memoryview) -> None:
        self.file.write(topic_id, timestamp_ns, data)

    def flush(self) -> int:
        return self.file.flush()

    def close(self, rosbag2_metadata: str | None = None) -> None:
        self.file.close(rosbag2_metadata)

    def abort(self) -> None:
        self.file.abort()


@dataclass
class _Counts:
    written: int = 0
    flushed: int = 0


@dataclass
class BagWriter:
    """Writes one rosbag2 bag folder. Not thread-safe: use it from one thread.

    Args:
        path: the bag folder to create (must not exist).
        settings: storage, split limits, write-out policy.

    Raises:
        BagError: (on :meth:`open`) the folder exists or cannot be created.
    """

    path: Path
    settings: WriterSettings = field(default_factory=WriterSettings)

    def __post_init__(self) -> None:
        self.path = Path(self.path)
        self.topics: list[TopicStat] = []
        self.files: list[FileStat] = []
        self._counts: list[_Counts] = []
        self._pending: dict[int, int] = {}
        self._storage: _McapStorage | _SqliteStorage | None = None
        self._last_flush = time.monotonic()
        self._closed = False

    # -- lifecycle ------------------------------------------------------------------

    def open(self) -> BagWriter:
        """Create the folder and the first storage file; returns self."""
        try:
            self.path.mkdir(parents=True)
        except FileExistsError as err:
            raise BagError(f"{self.path} exists already, not overwriting") from err
        except OSError as err:
            raise BagError(f"cannot create {self.path}: {err}") from err
        self._open_file()
        return self

    def __enter__(self) -> BagWriter:
        return self.open()

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def _open_file(self) -> None:
        name = f"{self.path.name}_{len(self.files)}{self.settings.storage.extension}"
        file_path = self.path / name
        storage: _McapStorage | _SqliteStorage
        if self.settings.storage is StorageId.MCAP:
            storage = _McapStorage(file_path, self.settings.fsync, self.settings.compression)
        else:
            storage = _SqliteStorage(file_path, self.settings.fsync)
        for tid, topic in enumerate(self.topics, start=1):
            storage.add_topic(tid, topic.spec)
        self._storage = storage
        self.files.append(FileStat(name))

    def _file_metadata_text(self) -> str:
        """The per-file rosbag2 metadata stored inside the storage file."""
        info = bag_metadata(self.settings.storage, [self.files[-1]], self.topics)
        return dump_yaml(info).strip()

    def _close_file(self) -> None:
        if self._storage is None:
            return
        self._account_flush()
        self._storage.flush()
        self._storage.close(self._file_metadata_text())
        self._storage = None

    def close(self) -> None:
        """Write out everything, finish the storage file and ``metadata.yaml``. Idempotent."""
        if self._closed or self._storage is None:
            self._closed = True
            return
        self._close_file()
        write_metadata_yaml(self.path, bag_metadata(self.settings.storage, self.files, self.topics))
        self._closed = True

    def abort(self) -> None:
        """Close the file as a crash would (pending messages lost, no summary). Idempotent."""
        if self._storage is not None:
            self._storage.abort()
            self._storage = None
        self._closed = True

    @property
    def is_open(self) -> bool:
        """True between :meth:`open` and :meth:`close` / :meth:`abort`."""
        return self._storage is not None

    # -- topics and messages ----------------------------------------------------------

    def add_topic(self, spec: TopicSpec) -> int:
        """Register a topic; returns its id (1, 2, ...) for :meth:`write`.

        Raises:
            BagError: the bag is not open, or the topic is already registered.
        """
        storage = self._require_open()
        if any(t.spec.name == spec.name for t in self.topics):
            raise BagError(f"topic {spec.name} is already in the bag")
        self.topics.append(TopicStat(spec))
        self._counts.append(_Counts())
        tid = len(self.topics)
        storage.add_topic(tid, spec)
        return tid

    def _require_open(self) -> _McapStorage | _SqliteStorage:
        if self._storage is None:
            raise BagError(f"bag {self.path} is not open")
        return self._storage

    def write(self, topic_id: int, timestamp_ns: int, data: bytes | memoryview) -> None:
        """Write one serialized message.

        Args:
            topic_id: from :meth:`add_topic`.
            timestamp_ns: receive time, ns since the epoch.
            data: CDR bytes.

        Raises:
            BagError: bag not open or unknown topic id.
        """
        storage = self._require_open()
        if not 1 <= topic_id <= len(self.topics):
            raise BagError(f"unknown topic id {topic_id}")
        current = self.files[-1]
        if current.count and self._split_due(storage, current, timestamp_ns):
            self.split()
            storage = self._require_open()
            current = self.files[-1]
        storage.write(topic_id, timestamp_ns, data)
        current.add(timestamp_ns)
        self.topics[topic_id - 1].count += 1
        self._counts[topic_id - 1].written += 1
        self._pending[topic_id] = self._pending.get(topic_id, 0) + 1
        if storage.pending_bytes >= self.settings.chunk_size:
            self.flush()
        else:
            self.flush_if_due()

    def _split_due(self, storage: _McapStorage | _SqliteStorage, current: FileStat, t_ns: int) -> bool:
        s = self.settings
        if s.max_bagfile_size and storage.size >= s.max_bagfile_size:
            return True
        return bool(s.max_bagfile_duration and (t_ns - current.start_ns) >= s.max_bagfile_duration * 1e9)

    def split(self) -> None:
        """Close the current storage file and continue in a new one."""
        self._require_open()
        self._close_file()
        write_metadata_yaml(self.path, bag_metadata(self.settings.storage, self.files, self.topics))
        self._open_file()

    def _account_flush(self) -> None:
        for tid, n in self._pending.items():
            self._counts[tid - 1].flushed += n
        self._pending.clear()
        self._last_flush = time.monotonic()

    def flush(self) -> int:
        """Write out the pending messages now (an MCAP chunk / a sqlite3 commit)."""
        storage = self._require_open()
        n = storage.flush()
        self._account_flush()
        return n

    def flush_if_due(self, now: float | None = None) -> int:
        """:meth:`flush` if ``flush_interval`` has passed since the last one (monotonic s)."""
        if self._storage is None:
            return 0
        now = time.monotonic() if now is None else now
        if now - self._last_flush >= self.settings.flush_interval:
            return self.flush()
        return 0

    def counts(self) -> dict[str, tuple[int, int]]:
        """Topic name -> (messages written, messages flushed to the file)."""
        return {t.spec.name: (c.written, c.flushed) for t, c in zip(self.topics, self._counts, strict=True)}
