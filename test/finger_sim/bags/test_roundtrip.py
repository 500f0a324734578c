"""Write-read round trips of finger_sim.bags.writer for both storages (rosbags' reader)."""

from __future__ import annotations

import os
import struct
from pathlib import Path

import numpy as np
import pytest
from rosbags.interfaces import QosDurability, QosReliability
from rosbags.rosbag2 import Reader

from finger_sim.bags.mcap_file import MAGIC, McapCompression, McapFormatError
from finger_sim.bags.mcap_recovery import scan_mcap
from finger_sim.bags.msgtypes import (
    BagTypeError,
    TypeResolver,
    make_qos,
    normalize_msgtype,
    publisher_qos,
    qos_from_policies,
    qos_from_yaml,
    qos_to_yaml,
    subscription_qos,
)
from finger_sim.bags.synth import STACK_TOPICS, stack_messages, write_synthetic_bag
from finger_sim.bags.writer import BagWriter, StorageId, TopicSpec, WriterSettings
from finger_sim.errors import BagError

STORAGES = [StorageId.MCAP, StorageId.SQLITE3]


def _read_all(path: Path) -> list[tuple[str, int, bytes]]:
    with Reader(path) as reader:
        return [(c.topic, int(t), bytes(d)) for c, t, d in reader.messages()]


@pytest.mark.parametrize("storage", STORAGES)
def test_roundtrip_keeps_every_message_byte_for_byte(tmp_path: Path, storage: StorageId) -> None:
    expected = [(s.topic, s.t_ns, s.data) for s in stack_messages(0.2, 500.0)]
    bag = tmp_path / "bag"
    counts = write_synthetic_bag(bag, storage=storage, duration=0.2, rate=500.0)
    got = _read_all(bag)
    assert sorted(got) == sorted(expected)
    assert sum(counts.values()) == len(expected) == 9 * 100
    with Reader(bag) as reader:
        assert reader.message_count == len(expected)
        assert {c.topic: c.msgcount for c in reader.connections} == counts
        assert {c.topic: c.msgtype for c in reader.connections} == {k: v[0] for k, v in STACK_TOPICS.items()}
        for c in reader.connections:
            assert c.digest.startswith("RIHS01_")
            assert c.msgdef.data.startswith(TypeResolver().resolve(c.msgtype).msgdef[:20])
            (qos,) = c.ext.offered_qos_profiles
            assert qos == STACK_TOPICS[c.topic][1]


@pytest.mark.parametrize("storage", STORAGES)
def test_split_by_size_makes_several_files_read_as_one_bag(tmp_path: Path, storage: StorageId) -> None:
    bag = tmp_path / "split"
    settings = WriterSettings(storage=storage, max_bagfile_size=storage.min_split_size, chunk_size=20_000)
    write_synthetic_bag(bag, settings=settings, duration=1.0, rate=500.0)
    files = sorted(bag.glob(f"*{storage.extension}"))
    assert len(files) >= 3
    assert [f.name for f in files][:2] == [f"split_0{storage.extension}", f"split_1{storage.extension}"]
    got = _read_all(bag)
    assert len(got) == 9 * 500
    assert [t for _, t, _ in got] == sorted(t for _, t, _ in got)


@pytest.mark.parametrize(("storage", "minimum"), [(StorageId.SQLITE3, 86_016), (StorageId.MCAP, 65_536)])
def test_a_split_size_below_what_one_file_needs_is_refused(storage: StorageId, minimum: int) -> None:
    with pytest.raises(BagError, match=f"below what one {storage.value} file needs.*at least {minimum} B"):
        WriterSettings(storage=storage, max_bagfile_size=2000)
    with pytest.raises(BagError, match=str(minimum)):
        WriterSettings(storage=storage, max_bagfile_size=minimum - 1)
    assert WriterSettings(storage=storage, max_bagfile_size=minimum).max_bagfile_size == minimum
    assert WriterSettings(storage=storage, max_bagfile_size=0).max_bagfile_size == 0


def test_compression_is_for_mcap_only() -> None:
    with pytest.raises(BagError, match="MCAP only"):
        WriterSettings(storage=StorageId.SQLITE3, compression=McapCompression.ZSTD)
    assert McapCompression.parse("ZSTD") is McapCompression.ZSTD
    assert McapCompression.parse("") is McapCompression.NONE
    with pytest.raises(BagError, match="unknown compression"):
        McapCompression.parse("brotli")


def test_split_by_duration(tmp_path: Path) -> None:
    bag = tmp_path / "dur"
    write_synthetic_bag(bag, settings=WriterSettings(max_bagfile_duration=0.1), duration=0.35, rate=200.0)
    assert len(list(bag.glob("*.mcap"))) == 4
    assert len(_read_all(bag)) == 9 * 70


@pytest.mark.parametrize("storage", STORAGES)
def test_flush_accounting_and_bad_use(tmp_path: Path, storage: StorageId) -> None:
    resolver = TypeResolver()
    bag = BagWriter(tmp_path / "b", WriterSettings(storage=storage, chunk_size=10**9, flush_interval=60.0))
    with pytest.raises(BagError):
        bag.add_topic(TopicSpec("/x", resolver.resolve("std_msgs/msg/Float64MultiArray")))
    bag.open()
    tid = bag.add_topic(TopicSpec("/x", resolver.resolve("std_msgs/msg/Float64MultiArray")))
    with pytest.raises(BagError):
        bag.add_topic(TopicSpec("/x", resolver.resolve("std_msgs/msg/Float64MultiArray")))
    with pytest.raises(BagError):
        bag.write(tid + 1, 1, b"")
    data = next(s.data for s in stack_messages(0.001) if s.topic == "/finger/effort_command")
    for i in range(5):
        bag.write(tid, 1_000 + i, data)
    assert bag.counts() == {"/x": (5, 0)}
    assert bag.flush() == 5
    assert bag.counts() == {"/x": (5, 5)}
    bag.close()
    bag.close()  # idempotent
    assert len(_read_all(tmp_path / "b")) == 5
    with pytest.raises(BagError):
        BagWriter(tmp_path / "b").open()


def test_writer_settings_are_validated() -> None:
    with pytest.raises(BagError):
        WriterSettings(chunk_size=0)
    with pytest.raises(BagError):
        WriterSettings(max_bagfile_size=-1)
    with pytest.raises(BagError):
        StorageId.parse("rosbag1")
    assert StorageId.parse(" SQLite3 ") is StorageId.SQLITE3


def test_mcap_layout_follows_the_spec(tmp_path: Path) -> None:
    bag = tmp_path / "m"
    write_synthetic_bag(bag, duration=0.05, rate=200.0)
    data = (bag / "m_0.mcap").read_bytes()
    assert data[:8] == MAGIC and data[-8:] == MAGIC
    summary_start, offsets_start, _crc = struct.unpack_from("<QQI", data, len(data) - 8 - 20)
    assert 0 < summary_start < offsets_start < len(data)
    scan = scan_mcap(data)
    assert scan.complete and scan.problem is None and not scan.torn
    assert sum(scan.contents.channel_counts().values()) == 9 * 10
    with pytest.raises(McapFormatError):
        scan_mcap(b"not an mcap file at all")


def test_type_resolver_finds_msg_files_in_share_dirs(tmp_path: Path) -> None:
    share = tmp_path / "share"
    (share / "finger_test_msgs" / "msg").mkdir(parents=True)
    (share / "finger_test_msgs" / "msg" / "Pair.msg").write_text(
        "std_msgs/Header header\nfloat64 a # [m]\nfinger_test_msgs/Inner inner\n", encoding="utf-8"
    )
    (share / "finger_test_msgs" / "msg" / "Inner.msg").write_text("int32[] values\n", encoding="utf-8")
    resolver = TypeResolver([share])
    info = resolver.resolve("finger_test_msgs/Pair")
    assert info.msgtype == "finger_test_msgs/msg/Pair"
    assert "MSG: finger_test_msgs/Inner" in info.msgdef and "MSG: std_msgs/Header" in info.msgdef
    assert info.rihs01.startswith("RIHS01_") and len(info.rihs01) == 7 + 64
    cls = resolver.typestore.types["finger_test_msgs/msg/Pair"]
    inner = resolver.typestore.types["finger_test_msgs/msg/Inner"]
    header = resolver.typestore.types["std_msgs/msg/Header"]
    stamp = resolver.typestore.types["builtin_interfaces/msg/Time"]
    msg = cls(header(stamp(1, 2), "f"), 0.5, inner(np.array([1, 2], dtype=np.int32)))
    blob = resolver.typestore.serialize_cdr(msg, cls.__msgtype__)
    assert resolver.deserialize(blob, "finger_test_msgs/msg/Pair").a == 0.5
    other = TypeResolver([share])
    other.register_definition("finger_test_msgs/msg/Pair", info.msgdef)
    assert other.deserialize(blob, "finger_test_msgs/msg/Pair").inner.values.tolist() == [1, 2]
    with pytest.raises(BagTypeError):
        resolver.resolve("finger_test_msgs/msg/Missing")
    with pytest.raises(BagTypeError):
        normalize_msgtype("JointState")


def test_qos_yaml_roundtrip_and_choices() -> None:
    sensor, command = make_qos(reliable=False, depth=5), make_qos(reliable=True, transient_local=True)
    assert qos_from_yaml(qos_to_yaml([sensor, command])) == [sensor, command]
    assert qos_from_yaml("") == []
    infinite = qos_from_policies(
        history=1,
        depth=0,
        reliability=2,
        durability=2,
        deadline_ns=2**63 - 1,
        lifespan_ns=0,
        liveliness=1,
        lease_ns=2**63 - 1,
    )
    assert infinite.deadline.sec == 0x7FFFFFFF and infinite.lifespan.sec == 0
    assert infinite.reliability is QosReliability.BEST_EFFORT
    assert subscription_qos([sensor, command], 100) == (False, False, 100)
    assert subscription_qos([command], 100) == (True, True, 100)
    assert publisher_qos([sensor]) == (False, False, 10)
    assert publisher_qos([command, command._replace(depth=50)]) == (True, True, 50)
    assert (
        publisher_qos([command, command._replace(durability=QosDurability.VOLATILE)]).transient_local is False
    )


def test_sqlite_file_is_self_contained_after_close(tmp_path: Path) -> None:
    bag = tmp_path / "s"
    write_synthetic_bag(bag, storage=StorageId.SQLITE3, duration=0.02, rate=500.0)
    assert sorted(os.listdir(bag)) == ["metadata.yaml", "s_0.db3"]  # no -wal/-shm left


def test_fsync_option_fsyncs_every_mcap_write_out(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from finger_sim.bags import mcap_file

    calls: list[int] = []
    monkeypatch.setattr(mcap_file.os, "fsync", calls.append)
    resolver = TypeResolver()
    for fsync in (False, True):
        calls.clear()
        settings = WriterSettings(fsync=fsync, chunk_size=10**9, flush_interval=60.0)
        with BagWriter(tmp_path / f"f{int(fsync)}", settings) as bag:
            tid = bag.add_topic(TopicSpec("/x", resolver.resolve("std_msgs/msg/Float64MultiArray")))
            data = next(s.data for s in stack_messages(0.001) if s.topic == "/finger/effort_command")
            for _ in range(3):
                bag.write(tid, 1, data)
                bag.flush()
        assert len(calls) == (3 + 1 if fsync else 0)  # three chunks and the close
