"""A crash-tolerant rosbag2 sqlite3 (``.db3``) file writer and its recovery (pure).

The tables are rosbag2's (schema version 4: ``schema``, ``metadata``, ``topics``,
``message_definitions``, ``messages`` with the ``timestamp_idx`` index), as written by
rosbag2's sqlite3 plugin and by rosbags, so every rosbag2 tool reads the file.

Crash safety (rosbag2's "resilient" storage preset): the database runs in WAL mode with
``synchronous=NORMAL`` (``FULL`` with ``fsync``); messages are collected in memory and
committed as one transaction by :meth:`Sqlite3File.flush` (the bag writer calls it every
``flush_interval`` seconds and whenever ``chunk_size`` bytes are pending). A SIGKILL loses only
the uncommitted messages; the WAL journal keeps every committed one. On close (and in
:func:`recover_sqlite`) the WAL is checkpointed into the ``.db3`` file and the journal
mode set back to DELETE, because readers open the file ``immutable`` and would not see
a WAL file.
"""

from __future__ import annotations

import sqlite3
from pathlib import Path
from typing import NamedTuple

from finger_sim.errors import BagError

SCHEMA_SQL = """
CREATE TABLE schema(schema_version INTEGER PRIMARY KEY, ros_distro TEXT NOT NULL);
CREATE TABLE metadata(id INTEGER PRIMARY KEY, metadata_version INTEGER NOT NULL, metadata TEXT NOT NULL);
CREATE TABLE topics(id INTEGER PRIMARY KEY, name TEXT NOT NULL, type TEXT NOT NULL,
  serialization_format TEXT NOT NULL, offered_qos_profiles TEXT NOT NULL,
  type_description_hash TEXT NOT NULL);
CREATE TABLE message_definitions(id INTEGER PRIMARY KEY, topic_type TEXT NOT NULL,
  encoding TEXT NOT NULL, encoded_message_definition TEXT NOT NULL,
  type_description_hash TEXT NOT NULL);
CREATE TABLE messages(id INTEGER PRIMARY KEY, topic_id INTEGER NOT NULL,
  timestamp INTEGER NOT NULL, data BLOB NOT NULL);
CREATE INDEX timestamp_idx ON messages (timestamp ASC);
INSERT INTO schema(schema_version, ros_distro) VALUES (4, 'jazzy');
"""

METADATA_VERSION = 9


class Sqlite3File:
    """Writes one ``.db3`` file of a rosbag2 bag.

    Args:
        path: the file to create (must not exist).
        fsync: ``synchronous=FULL`` (every commit survives power loss) instead of NORMAL.

    Raises:
        BagError: the file exists or cannot be created.
    """

    def __init__(self, path: Path, *, fsync: bool = False) -> None:
        self.path = Path(path)
        if self.path.exists():
            raise BagError(f"{self.path} exists already")
        try:
            self._conn: sqlite3.Connection | None = sqlite3.connect(
                self.path, isolation_level=None, check_same_thread=False
            )
            self._conn.execute("PRAGMA journal_mode=WAL")
            self._conn.execute(f"PRAGMA synchronous={'FULL' if fsync else 'NORMAL'}")
            self._conn.executescript("BEGIN;" + SCHEMA_SQL + "COMMIT;")
        except sqlite3.Error as err:
            raise BagError(f"cannot create {self.path}: {err}") from err
        self._rows: list[tuple[int, int, bytes]] = []
        self._bytes = 0
        self.size = self.path.stat().st_size

    @property
    def pending_bytes(self) -> int:
        """Bytes of messages not yet committed."""
        return self._bytes

    def _db(self) -> sqlite3.Connection:
        if self._conn is None:
            raise BagError(f"{self.path} is closed")
        return self._conn

    def add_definition(self, msgtype: str, encoding: str, msgdef: str, rihs01: str) -> None:
        """Store a type's definition (committed at once)."""
        self._db().execute(
            "INSERT INTO message_definitions (topic_type, encoding, encoded_message_definition,"
            " type_description_hash) VALUES (?, ?, ?, ?)",
            (msgtype, encoding, msgdef, rihs01),
        )

    def add_topic(self, topic_id: int, name: str, msgtype: str, qos_yaml: str, rihs01: str) -> None:
        """Store a topic (committed at once)."""
        self._db().execute(
            "INSERT INTO topics VALUES (?, ?, ?, ?, ?, ?)", (topic_id, name, msgtype, "cdr", qos_yaml, rihs01)
        )

    def write(self, topic_id: int, timestamp_ns: int, data: bytes | memoryview) -> None:
        """Buffer one serialized message (committed by the next :meth:`flush`)."""
        blob = bytes(data)
        self._rows.append((topic_id, timestamp_ns, blob))
        self._bytes += len(blob) + 24
        self.size += len(blob) + 24

    def flush(self) -> int:
        """Commit the buffered messages in one transaction; returns how many."""
        if not self._rows:
            return 0
        rows, self._rows, self._bytes = self._rows, [], 0
        db = self._db()
        try:
            db.execute("BEGIN")
            db.executemany("INSERT INTO messages (topic_id, timestamp, data) VALUES (?, ?, ?)", rows)
            db.execute("COMMIT")
        except sqlite3.Error as err:
            raise BagError(f"cannot write to {self.path}: {err}") from err
        return len(rows)

    def close(self, rosbag2_metadata: str | None = None) -> None:
        """Commit, store the metadata row, fold the WAL into the file, close. Idempotent."""
        if self._conn is None:
            return
        self.flush()
        db = self._conn
        if rosbag2_metadata is not None:
            db.execute(
                "INSERT INTO metadata (metadata_version, metadata) VALUES (?, ?)",
                (METADATA_VERSION, rosbag2_metadata),
            )
        db.execute("PRAGMA journal_mode=DELETE")
        db.close()
        self._conn = None
        self.size = self.path.stat().st_size

    def abort(self) -> None:
        """Close without committing the buffered messages (what a crash leaves). Idempotent."""
        if self._conn is not None:
            self._conn.close()
            self._conn = None
        self._rows = []


class SqliteRecovery(NamedTuple):
    """What :func:`recover_sqlite` found.

    Attributes:
        topics: topic id -> (name, type, qos YAML, type hash).
        counts: topic id -> messages.
        time_range: (first, last) receive time in ns, (0, 0) without messages.
        definitions: type -> (encoding, definition text).
        closed: the writer had stored its metadata row (it was closed properly).
        has_schema: the rosbag2 tables exist (False: the writer was killed before its
            first commit, e.g. during a split: an empty file).
    """

    topics: dict[int, tuple[str, str, str, str]]
    counts: dict[int, int]
    time_range: tuple[int, int]
    definitions: dict[str, tuple[str, str]]
    closed: bool
    has_schema: bool = True


def recover_sqlite(path: Path, *, dry_run: bool = False) -> SqliteRecovery:
    """Fold a crashed writer's WAL journal into the ``.db3`` file and read what it holds.

    Args:
        path: the ``.db3`` file (its ``-wal`` journal beside it, if any).
        dry_run: read only (a WAL journal is then read but left as it is).

    Returns:
        Topics, counts, time range and definitions found (``has_schema`` False and
        nothing else for a file whose writer died before its first commit).

    Raises:
        BagError: the file is not a readable rosbag2 sqlite3 database.
    """
    if not Path(path).is_file():
        raise BagError(f"{path} does not exist")
    try:
        conn = sqlite3.connect(path, isolation_level=None)
    except sqlite3.Error as err:
        raise BagError(f"cannot open {path}: {err}") from err
    try:
        if not dry_run:
            conn.execute("PRAGMA journal_mode=DELETE")  # checkpoints the WAL into the file
        check = conn.execute("PRAGMA quick_check").fetchone()
        if not check or check[0] != "ok":
            raise BagError(f"{path} fails the sqlite3 integrity check: {check}")
        tables = {
            str(r[0]) for r in conn.execute("SELECT name FROM sqlite_master WHERE type = 'table'")
        }
        if not {"topics", "messages"} <= tables:
            return SqliteRecovery({}, {}, (0, 0), {}, False, has_schema=False)
        topics = {
            int(r[0]): (str(r[1]), str(r[2]), str(r[3]), str(r[4]))
            for r in conn.execute(
                "SELECT id, name, type, offered_qos_profiles, type_description_hash FROM topics"
            )
        }
        counts = dict.fromkeys(topics, 0)
        for tid, n in conn.execute("SELECT topic_id, COUNT(*) FROM messages GROUP BY topic_id"):
            counts[int(tid)] = int(n)
        lo, hi = conn.execute("SELECT MIN(timestamp), MAX(timestamp) FROM messages").fetchone()
        definitions = {
            str(r[0]): (str(r[1]), str(r[2]))
            for r in conn.execute(
                "SELECT topic_type, encoding, encoded_message_definition FROM message_definitions"
            )
        }
        closed = bool(conn.execute("SELECT COUNT(*) FROM metadata").fetchone()[0])
    except sqlite3.Error as err:
        raise BagError(f"{path} is not a readable rosbag2 sqlite3 file: {err}") from err
    finally:
        conn.close()
    return SqliteRecovery(topics, counts, (int(lo or 0), int(hi or 0)), definitions, closed)


def store_sqlite_metadata(path: Path, rosbag2_metadata: str) -> None:
    """Replace the ``metadata`` table's row with ``rosbag2_metadata`` (YAML text).

    Raises:
        BagError: the database cannot be written.
    """
    try:
        conn = sqlite3.connect(path, isolation_level=None)
        try:
            conn.execute("DELETE FROM metadata")
            conn.execute(
                "INSERT INTO metadata (metadata_version, metadata) VALUES (?, ?)",
                (METADATA_VERSION, rosbag2_metadata),
            )
            conn.execute("PRAGMA journal_mode=DELETE")
        finally:
            conn.close()
    except sqlite3.Error as err:
        raise BagError(f"cannot store metadata in {path}: {err}") from err
