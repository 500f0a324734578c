"""``finger-bag reindex`` never loses what is on disk: compressed MCAP bags written by the
official ``mcap`` Writer, torn and corrupt files, and bags killed during a split."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer
from rosbags.rosbag2 import Reader

from finger_sim.bags.cli import main as bag_main
from finger_sim.bags.mcap_file import McapCompression
from finger_sim.bags.mcap_recovery import scan_mcap
from finger_sim.bags.msgtypes import TypeResolver, qos_to_yaml
from finger_sim.bags.reindex import reindex
from finger_sim.bags.synth import STACK_TOPICS, stack_messages
from finger_sim.errors import BagError

PER_CHUNK = 100


def _official_bag(bag: Path, compression: CompressionType, n: int) -> Path:
    """A rosbag2 MCAP bag of ``n`` stack messages written with the official ``mcap`` Writer,
    a chunk every ``PER_CHUNK`` messages (no metadata.yaml: as if copied without it)."""
    resolver = TypeResolver()
    bag.mkdir()
    path = bag / f"{bag.name}_0.mcap"
    with open(path, "wb") as fd:
        writer = Writer(fd, chunk_size=2**40, compression=compression)
        writer.start(profile="ros2", library="test")
        schemas: dict[str, int] = {}
        channels: dict[str, int] = {}
        for topic, (msgtype, qos) in STACK_TOPICS.items():
            info = resolver.resolve(msgtype)
            if msgtype not in schemas:
                schemas[msgtype] = writer.register_schema(msgtype, "ros2msg", info.msgdef.encode())
            metadata = {"offered_qos_profiles": qos_to_yaml([qos]), "topic_type_hash": info.rihs01}
            channels[topic] = writer.register_channel(topic, "cdr", schemas[msgtype], metadata)
        for i, s in enumerate(stack_messages(10.0, 1000.0, resolver=resolver)):
            if i == n:
                break
            writer.add_message(channels[s.topic], s.t_ns, s.data, s.t_ns, i)
            if (i + 1) % PER_CHUNK == 0:
                writer.flush()
        writer.finish()
    return path


def _official_count(path: Path) -> int:
    with open(path, "rb") as fd:
        return sum(1 for _ in make_reader(fd).iter_messages())


def _rosbags_count(bag: Path) -> int:
    with Reader(bag) as reader:
        return sum(1 for _ in reader.messages())


def _chunk_offsets(path: Path) -> list[tuple[int, int]]:
    """(offset, length) of every chunk, from the official reader's summary."""
    with open(path, "rb") as fd:
        summary = make_reader(fd).get_summary()
    assert summary is not None
    return [(c.chunk_start_offset, c.chunk_length) for c in summary.chunk_indexes]


COMPRESSIONS = [CompressionType.ZSTD, CompressionType.LZ4]


@pytest.mark.parametrize("compression", COMPRESSIONS)
def test_a_complete_compressed_bag_is_left_byte_for_byte(
    tmp_path: Path, compression: CompressionType, capsys: pytest.CaptureFixture[str]
) -> None:
    bag = tmp_path / "full"
    path = _official_bag(bag, compression, 5000)
    before = path.read_bytes()
    assert bag_main(["reindex", str(bag)]) == 0
    out = capsys.readouterr().out
    assert "full_0.mcap: complete, 5000 messages" in out
    assert path.read_bytes() == before
    assert _rosbags_count(bag) == 5000
    report = reindex(bag)  # and again, through the API
    assert report.messages == 5000 and report.files[0].was_complete and report.files[0].dropped_bytes == 0


@pytest.mark.parametrize("compression", COMPRESSIONS)
def test_a_torn_compressed_bag_keeps_every_complete_chunk(
    tmp_path: Path, compression: CompressionType
) -> None:
    bag = tmp_path / "torn"
    path = _official_bag(bag, compression, 5000)
    chunks = _chunk_offsets(path)
    j = 37  # cut into the middle of chunk 37: chunks 0..36 are complete
    offset, length = chunks[j]
    path.write_bytes(path.read_bytes()[: offset + length // 2])
    report = reindex(bag)
    assert report.messages == j * PER_CHUNK
    assert report.files[0].dropped_bytes == length // 2
    assert _official_count(path) == j * PER_CHUNK
    assert _rosbags_count(bag) == j * PER_CHUNK
    scan = scan_mcap(path.read_bytes())
    assert scan.complete and len(scan.contents.chunks) == j
    assert {c.compression for c in scan.contents.chunks} == {McapCompression(compression.name.lower())}
    assert not list(bag.glob("*.tmp"))


def test_a_corrupt_chunk_is_refused_and_the_file_left_unchanged(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bag = tmp_path / "bad"
    path = _official_bag(bag, CompressionType.ZSTD, 3000)
    chunks = _chunk_offsets(path)
    data = bytearray(path.read_bytes()[: chunks[20][0] + 10])  # torn after chunk 19
    offset, length = chunks[5]
    data[offset + length - 20] ^= 0xFF  # a flipped bit inside chunk 5's compressed data
    path.write_bytes(bytes(data))
    with pytest.raises(BagError, match=r"cannot be read.*left unchanged"):
        reindex(bag)
    assert path.read_bytes() == bytes(data)
    assert bag_main(["reindex", str(bag)]) == 2
    assert f"byte {offset}" in capsys.readouterr().err
    assert path.read_bytes() == bytes(data)
    assert not (bag / "metadata.yaml").exists()


def test_an_unknown_chunk_compression_is_refused(tmp_path: Path) -> None:
    bag = tmp_path / "odd"
    path = _official_bag(bag, CompressionType.ZSTD, 1000)
    offset, _ = _chunk_offsets(path)[3]
    data = path.read_bytes()
    at = data.index(b"zstd", offset)
    torn = data[:at] + b"zstx" + data[at + 4 : _chunk_offsets(path)[8][0] + 3]
    path.write_bytes(torn)
    with pytest.raises(BagError, match="'zstx' is not supported"):
        reindex(bag)
    assert path.read_bytes() == torn


# --- killed during a split ------------------------------------------------------------

# Records the stack's topics, splitting at the storage's minimum size; SIGKILLs itself at
# the sqlite3 statement of the second file named in argv[3] (or, for MCAP, right after
# the second file was created: 'empty' before its header reaches the disk, 'header'
# after), printing the counts first.
_KILLED_IN_SPLIT = """
import json, os, signal, sqlite3, sys
from pathlib import Path
from finger_sim.bags import mcap_file
from finger_sim.bags.synth import STACK_TOPICS, stack_messages
from finger_sim.bags.msgtypes import TypeResolver
from finger_sim.bags.writer import BagWriter, StorageId, TopicSpec, WriterSettings
path, storage, at = Path(sys.argv[1]), StorageId(sys.argv[2]), sys.argv[3]
bag = None
def die():
    print(json.dumps(bag.counts()), flush=True)
    os.kill(os.getpid(), signal.SIGKILL)
real_connect = sqlite3.connect
def connect(p, *a, **k):
    conn = real_connect(p, *a, **k)
    if str(p).endswith("_1.db3"):
        conn.set_trace_callback(lambda sql: at in sql and die())
    return conn
sqlite3.connect = connect
class McapFile(mcap_file.McapFile):
    def __init__(self, p, **k):
        super().__init__(p, **k)
        if str(p).endswith("_1.mcap"):
            if at == "header":
                self._fd.flush()
            die()
import finger_sim.bags.writer as w
w.McapFile = McapFile
r = TypeResolver()
settings = WriterSettings(storage=storage, max_bagfile_size=storage.min_split_size, chunk_size=16384)
bag = BagWriter(path, settings).open()
ids = {t: bag.add_topic(TopicSpec(t, r.resolve(mt), (q,))) for t, (mt, q) in STACK_TOPICS.items()}
for s in stack_messages(10.0, 1000.0, resolver=r):
    bag.write(ids[s.topic], s.t_ns, s.data)
"""

# As the issue saw it: the new file 0 bytes plus a hot rollback '-journal' (an sqlite3
# writer in rollback-journal mode killed inside its first transaction).
_ROLLBACK_JOURNAL = """
import os, signal, sqlite3, sys
conn = sqlite3.connect(sys.argv[1], isolation_level=None)
conn.execute("PRAGMA journal_mode=DELETE")
conn.execute("BEGIN")
conn.execute("CREATE TABLE topics(id INTEGER PRIMARY KEY, name TEXT NOT NULL)")
conn.execute("INSERT INTO topics VALUES (1, '/x')")
os.kill(os.getpid(), signal.SIGKILL)
"""


def _run_killed(code: str, *args: str) -> str:
    proc = subprocess.run(
        [sys.executable, "-c", code, *args], capture_output=True, text=True, timeout=120, check=False
    )
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    return proc.stdout


def _check_split_recovery(bag: Path, ext: str, counts: dict[str, list[int]]) -> None:
    flushed = sum(f for _, f in counts.values())
    assert flushed > 0
    report = reindex(bag)
    names = [f"{bag.name}_0{ext}", f"{bag.name}_1{ext}"]
    assert [(f.path, f.removed) for f in report.files] == [(names[0], False), (names[1], True)]
    assert report.messages == flushed
    assert sorted(p.name for p in bag.iterdir()) == sorted([f"{bag.name}_0{ext}", "metadata.yaml"])
    meta = (bag / "metadata.yaml").read_text(encoding="utf-8")
    assert f"{bag.name}_1" not in meta
    assert _rosbags_count(bag) == flushed


@pytest.mark.parametrize("at", ["PRAGMA journal_mode", "CREATE TABLE messages", "COMMIT"])
def test_a_sqlite3_bag_killed_during_a_split_is_recovered(tmp_path: Path, at: str) -> None:
    bag = tmp_path / "split"
    counts = json.loads(_run_killed(_KILLED_IN_SPLIT, str(bag), "sqlite3", at))
    assert (bag / "split_1.db3").exists()
    _check_split_recovery(bag, ".db3", counts)


def test_a_zero_byte_db3_with_a_hot_journal_is_removed(tmp_path: Path) -> None:
    bag = tmp_path / "split"
    counts = json.loads(_run_killed(_KILLED_IN_SPLIT, str(bag), "sqlite3", "CREATE TABLE messages"))
    for p in bag.glob("split_1.db3*"):
        p.unlink()
    _run_killed(_ROLLBACK_JOURNAL, str(bag / "split_1.db3"))
    assert (bag / "split_1.db3").stat().st_size == 0
    assert (bag / "split_1.db3-journal").exists()
    assert bag_main(["reindex", str(bag), "--dry-run"]) == 0
    assert (bag / "split_1.db3").exists()  # a dry run removes nothing
    _check_split_recovery(bag, ".db3", counts)


@pytest.mark.parametrize("at", ["empty", "header"])
def test_an_mcap_bag_killed_during_a_split_is_recovered(tmp_path: Path, at: str) -> None:
    bag = tmp_path / "split"
    counts = json.loads(_run_killed(_KILLED_IN_SPLIT, str(bag), "mcap", at))
    size = (bag / "split_1.mcap").stat().st_size
    assert (size == 0) == (at == "empty")
    _check_split_recovery(bag, ".mcap", counts)


def test_an_empty_only_file_is_not_removed(tmp_path: Path) -> None:
    bag = tmp_path / "lonely"
    bag.mkdir()
    _run_killed(_ROLLBACK_JOURNAL, str(bag / "lonely_0.db3"))
    with pytest.raises(BagError, match="only file"):
        reindex(bag)
    assert (bag / "lonely_0.db3").exists()


def test_a_copy_with_fewer_messages_does_not_replace_the_original(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from finger_sim.bags import mcap_recovery

    bag = tmp_path / "short"
    path = _official_bag(bag, CompressionType.LZ4, 1000)
    torn = path.read_bytes()[: _chunk_offsets(path)[6][0] + 7]
    path.write_bytes(torn)
    real = mcap_recovery.count_messages
    monkeypatch.setattr(mcap_recovery, "count_messages", lambda p: real(p) - 1)  # a copy that lost one
    with pytest.raises(BagError, match="the repaired copy holds 599 messages, the original 600"):
        reindex(bag)
    assert path.read_bytes() == torn
    assert sorted(p.name for p in bag.iterdir()) == ["short_0.mcap"]
