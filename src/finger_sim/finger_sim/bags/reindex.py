"""Recover a bag whose writer died (SIGKILL, power loss): ``finger-bag reindex`` (pure).

Like ``ros2 bag reindex``, it rebuilds what the writer did not get to write, from what is
on disk: for MCAP files the summary (schemas, channels, chunk indexes, statistics) and
footer, after cutting a torn trailing record (:func:`finger_sim.bags.mcap_file.recover_mcap`);
for sqlite3 files it folds the WAL journal into the ``.db3`` file
(:func:`finger_sim.bags.sqlite_file.recover_sqlite`); then ``metadata.yaml`` for the whole bag.
Every complete message on disk is kept. Running it on a bag that was closed properly
changes nothing but rewrites an identical ``metadata.yaml``.

What survives a SIGKILL of the recorder (``finger-bag reindex BAG`` afterwards):

* MCAP (ours): every chunk written out, i.e. all but the last ``chunk_size`` bytes
  (256 KiB) or ``flush_interval`` (0.5 s) of messages, whichever is less, plus what
  was still queued. Measured with the stack's nine topics at 1 kHz, killed right
  after the last message (``bench/bench_recorder.py --duration 20 --sigkill``):
  97.7-99.1 % recovered, the last 180-490 ms lost (2 shared cores, load 5-8).
* sqlite3 (ours, WAL journal, a commit per write-out): every committed transaction,
  the same bound; measured 98.8 % (the last 250 ms lost).
* For comparison, rosbags' own writer: MCAP keeps its 1 MiB chunks (92.7 % of 90 000
  messages, the last ~0.7 s lost, recovered by this reindex); sqlite3 commits only at
  close, so nothing survives (0 of 90 000).
* Power loss: what the OS had written to disk; with ``fsync: true`` every write-out is
  fsync-ed (MCAP) or committed with ``synchronous=FULL`` (sqlite3).
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import NamedTuple

from finger_sim.bags.mcap_file import McapContents, recover_mcap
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
        dropped_bytes: bytes of a torn trailing record cut off (MCAP; 0 for sqlite3).
    """

    path: str
    messages: int
    was_complete: bool
    dropped_bytes: int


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


def reindex(bag_dir: Path, *, dry_run: bool = False) -> ReindexReport:
    """Recover every storage file of a bag and rewrite its ``metadata.yaml``.

    Args:
        bag_dir: the bag folder.
        dry_run: report only; change nothing.

    Returns:
        What was found and kept.

    Raises:
        BagError: not a bag folder, or a file that cannot be recovered.
    """
    storage, paths = storage_files(bag_dir)
    files: list[FileStat] = []
    reports: list[FileReport] = []
    topics: dict[str, TopicStat] = {}
    for path in paths:
        if storage is StorageId.MCAP:

            def per_file(contents: McapContents, name: str = path.name) -> str:
                stat = _mcap_file_stat(name, contents)
                return dump_yaml(bag_metadata(storage, [stat], _mcap_topics(contents))).strip()

            rec = recover_mcap(path, per_file, dry_run=dry_run)
            stat = _mcap_file_stat(path.name, rec.contents)
            file_topics = _mcap_topics(rec.contents)
            reports.append(FileReport(path.name, stat.count, rec.was_complete, rec.dropped_bytes))
        else:
            srec = recover_sqlite(path, dry_run=dry_run)
            file_topics = []
            for tid, (name, msgtype, qos_yaml, rihs01) in sorted(srec.topics.items()):
                encoding_def = srec.definitions.get(msgtype, ("ros2msg", ""))
                spec = TopicSpec(
                    name, TypeInfo(msgtype, encoding_def[1], rihs01), tuple(qos_from_yaml(qos_yaml))
                )
                file_topics.append(TopicStat(spec, srec.counts.get(tid, 0)))
            lo, hi = srec.time_range
            count = sum(srec.counts.values())
            stat = FileStat(path.name, lo if count else 2**63 - 1, hi, count)
            if not dry_run:
                store_sqlite_metadata(path, dump_yaml(bag_metadata(storage, [stat], file_topics)).strip())
            reports.append(FileReport(path.name, count, srec.closed, 0))
        files.append(stat)
        _merge(topics, file_topics)
    metadata_path = None
    if not dry_run:
        metadata_path = write_metadata_yaml(
            Path(bag_dir), bag_metadata(storage, files, list(topics.values()))
        )
    return ReindexReport(storage, reports, {k: v.count for k, v in topics.items()}, metadata_path)
