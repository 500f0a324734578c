"""Recover a bag whose writer died (SIGKILL, power loss): ``finger-bag reindex`` (pure).

Like ``ros2 bag reindex``, it rebuilds what the writer did not get to write, from what is
on disk, and never loses a message that is on disk:

* MCAP: a complete file is left as it is; a torn one is copied, every complete record
  kept (zstd and lz4 chunks are read), with the official ``mcap`` Writer beside the
  original, and the copy replaces it only if it holds at least as many messages
  (:func:`finger_sim.bags.mcap_recovery.recover_mcap`). A file with a complete but
  unreadable record (a corrupt chunk, an unknown compression) is refused with the
  reason and left unchanged.
* sqlite3: the WAL journal is folded into the ``.db3`` file
  (:func:`finger_sim.bags.sqlite_file.recover_sqlite`).
* An empty or unfinished last file (the writer killed during a split: a ``.db3`` of
  0 bytes or without its tables, plus its ``-journal``; an ``.mcap`` without a
  complete message) is removed with its journal files.

Then ``metadata.yaml`` is rewritten for the files kept. Running it on a bag that was
closed properly changes nothing but rewrites an identical ``metadata.yaml``.

What survives a SIGKILL of the recorder: every write-out (an MCAP chunk, a sqlite3
commit), i.e. all but the last ``chunk_size`` bytes or ``flush_interval`` seconds of
messages, whichever is less, plus what was still queued; measured figures are in the
README (``bench/bench_recorder.py --duration 20 --sigkill [--storage sqlite3]``).
Power loss: what the OS had written to disk; with ``fsync: true`` every write-out is
fsync-ed (MCAP) or committed with ``synchronous=FULL`` (sqlite3).
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import NamedTuple

from finger_sim.bags.mcap_recovery import McapContents, is_unstarted, recover_mcap
from finger_sim.bags.msgtypes import TypeInfo, qos_from_yaml
from finger_sim.bags.sqlite_file import recover_sqlite, store_sqlite_metadata
from finger_sim.bags.writer import (
    FileStat,
    StorageId,
    TopicSpec,
    TopicStat,
    bag_metadata,
    dump_yaml,
    write_metadata_yaml,
)
from finger_sim.errors import BagError


class FileReport(NamedTuple):
    """One storage file after recovery.

    Attributes:
        path: file name inside the bag folder.
        messages: complete messages kept.
        was_complete: the writer had closed it properly.
        dropped_bytes: bytes of a torn tail not carried into the repaired file (MCAP;
            0 for sqlite3).
        removed: an empty, unfinished last file that was removed (``dry_run``: would be).
    """

    path: str
    messages: int
    was_complete: bool
    dropped_bytes: int
    removed: bool = False


class ReindexReport(NamedTuple):
    """What :func:`reindex` did: storage, the files, per-topic counts, ``metadata.yaml`` path."""

    storage: StorageId
    files: list[FileReport]
    topics: dict[str, int]
    metadata_path: Path | None

    @property
    def messages(self) -> int:
        """Messages in the recovered bag."""
        return sum(f.messages for f in self.files)


def _split_index(path: Path) -> tuple[int, str]:
    match = re.search(r"_(\d+)$", path.stem)
    return (int(match.group(1)) if match else -1, path.name)


def storage_files(bag_dir: Path) -> tuple[StorageId, list[Path]]:
    """The bag's storage and its files in split order.

    Raises:
        BagError: no storage files, or both kinds.
    """
    bag_dir = Path(bag_dir)
    if not bag_dir.is_dir():
        raise BagError(f"{bag_dir} is not a bag folder")
    mcaps = sorted(bag_dir.glob("*.mcap"), key=_split_index)
    dbs = sorted(bag_dir.glob("*.db3"), key=_split_index)
    if mcaps and dbs:
        raise BagError(f"{bag_dir} holds both .mcap and .db3 files")
    if mcaps:
        return StorageId.MCAP, mcaps
    if dbs:
        return StorageId.SQLITE3, dbs
    raise BagError(f"{bag_dir} holds no .mcap or .db3 file")


def _mcap_topics(contents: McapContents) -> list[TopicStat]:
    counts = contents.channel_counts()
    out: list[TopicStat] = []
    for cid, channel in sorted(contents.channels.items()):
        schema = contents.schemas.get(channel.schema_id)
        if schema is None:
            raise BagError(f"channel {channel.topic} refers to a missing schema {channel.schema_id}")
        info = TypeInfo(schema.name, schema.data.decode(), channel.metadata.get("topic_type_hash", ""))
        qos = tuple(qos_from_yaml(channel.metadata.get("offered_qos_profiles", "")))
        out.append(TopicStat(TopicSpec(channel.topic, info, qos), counts.get(cid, 0)))
    return out


def _mcap_file_stat(name: str, contents: McapContents) -> FileStat:
    start, end = contents.time_range()
    return FileStat(name, start, end, sum(contents.channel_counts().values()))


def _merge(into: dict[str, TopicStat], topics: list[TopicStat]) -> None:
    for t in topics:
        have = into.get(t.spec.name)
        if have is None:
            into[t.spec.name] = TopicStat(t.spec, t.count)
        else:
            have.count += t.count


def _remove_with_journals(path: Path) -> None:
    """Delete a storage file and its sqlite3 journal files, if any.

    Raises:
        BagError: a file cannot be deleted.
    """
    for p in (path, *(path.with_name(path.name + s) for s in ("-journal", "-wal", "-shm"))):
        try:
            p.unlink(missing_ok=True)
        except OSError as err:
            raise BagError(f"cannot remove {p}: {err}") from err


def _recover_sqlite_file(
    path: Path, dry_run: bool, removable: bool
) -> tuple[FileStat, list[TopicStat], FileReport]:
    """Recover one ``.db3`` file; an unfinished one without messages is removed if ``removable``.

    Raises:
        BagError: unreadable, or without rosbag2 tables and not removable.
    """
    srec = recover_sqlite(path, dry_run=dry_run)
    if (not srec.has_schema or (not srec.closed and not sum(srec.counts.values()))) and removable:
        if not dry_run:
            _remove_with_journals(path)
        return FileStat(path.name), [], FileReport(path.name, 0, False, 0, removed=True)
    if not srec.has_schema:
        raise BagError(
            f"{path} has no rosbag2 tables (its writer died before the first commit) and is the "
            "bag's only file: nothing to recover"
        )
    file_topics = []
    for tid, (name, msgtype, qos_yaml, rihs01) in sorted(srec.topics.items()):
        encoding_def = srec.definitions.get(msgtype, ("ros2msg", ""))
        spec = TopicSpec(name, TypeInfo(msgtype, encoding_def[1], rihs01), tuple(qos_from_yaml(qos_yaml)))
        file_topics.append(TopicStat(spec, srec.counts.get(tid, 0)))
    lo, hi = srec.time_range
    count = sum(srec.counts.values())
    stat = FileStat(path.name, lo if count else 2**63 - 1, hi, count)
    report = FileReport(path.name, count, srec.closed, 0)
    if not dry_run:
        store_sqlite_metadata(path, dump_yaml(bag_metadata(StorageId.SQLITE3, [stat], file_topics)).strip())
    return stat, file_topics, report


def _recover_mcap_file(path: Path, dry_run: bool) -> tuple[FileStat, list[TopicStat], FileReport]:
    def per_file(contents: McapContents) -> str:
        stat = _mcap_file_stat(path.name, contents)
        return dump_yaml(bag_metadata(StorageId.MCAP, [stat], _mcap_topics(contents))).strip()

    rec = recover_mcap(path, per_file, dry_run=dry_run)
    stat = _mcap_file_stat(path.name, rec.contents)
    report = FileReport(path.name, rec.messages, rec.was_complete, rec.dropped_bytes)
    return stat, _mcap_topics(rec.contents), report


def reindex(bag_dir: Path, *, dry_run: bool = False) -> ReindexReport:
    """Recover every storage file of a bag and rewrite its ``metadata.yaml``.

    An empty or unfinished last file (no complete message, writer killed during a split)
    is removed, if the bag has other files; any other file that cannot be read stops the
    reindex with the reason, before ``metadata.yaml`` is touched.

    Args:
        bag_dir: the bag folder.
        dry_run: report only; change nothing.

    Returns:
        What was found, kept and removed.

    Raises:
        BagError: not a bag folder, or a file that cannot be recovered without losing
            data (left unchanged).
    """
    storage, paths = storage_files(bag_dir)
    files: list[FileStat] = []
    reports: list[FileReport] = []
    topics: dict[str, TopicStat] = {}
    for i, path in enumerate(paths):
        removable = i == len(paths) - 1 and len(paths) > 1
        if storage is StorageId.MCAP:
            if removable and is_unstarted(path):
                reports.append(FileReport(path.name, 0, False, path.stat().st_size, removed=True))
                if not dry_run:
                    _remove_with_journals(path)
                continue
            stat, file_topics, report = _recover_mcap_file(path, dry_run)
        else:
            stat, file_topics, report = _recover_sqlite_file(path, dry_run, removable)
            if report.removed:
                reports.append(report)
                continue
        reports.append(report)
        files.append(stat)
        _merge(topics, file_topics)
    metadata_path = None
    if not dry_run:
        metadata_path = write_metadata_yaml(
            Path(bag_dir), bag_metadata(storage, files, list(topics.values()))
        )
    return ReindexReport(storage, reports, {k: v.count for k, v in topics.items()}, metadata_path)
