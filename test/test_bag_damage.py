"""Damaged and killed bags: a damaged chunk costs only its own messages, and ``mpr_bag reindex`` turns a
killed writer's bag into one that rosbags, the mcap library's indexed reader and ours open.

What survives is counted against the undamaged original as the mcap library reads it (its own parser, chunk
by chunk through the original's chunk index), never against our reader.
"""
import shutil
import subprocess
import sys
from io import BytesIO
from pathlib import Path

import pytest
from mcap.data_stream import ReadDataStream
from mcap.reader import make_reader
from mcap.records import Chunk, Footer
from mcap.stream_reader import StreamReader, breakup_chunk
from rclpy.serialization import serialize_message
from rosbags.rosbag2 import Reader as RosbagsReader

from msg_bridge.bag import BagReader, BagWriter
from msg_bridge.bag.cli import main as mpr_bag, reindex
from msg_bridge.bag.metadata import read_metadata
from msg_bridge.qos import STEP_QOS
from test_bag import contract_messages, random_episodes, write_ours

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "bags" / "push_sampling" / "push_sampling_0.mcap"
BLOCK = 4096


def key(m):
    """A message as stored, whichever reader read it."""
    return (m.topic, m.log_time, m.publish_time, bytes(m.data), m.sequence)


def chunks_of(mcap_file):
    """[(start, end, messages)] of every chunk, in file order, read by the mcap library."""
    data = Path(mcap_file).read_bytes()
    with open(mcap_file, "rb") as f:
        summary = make_reader(f).get_summary()
    topics = {c.id: c.topic for c in summary.channels.values()}
    out = []
    for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
        end = ci.chunk_start_offset + ci.chunk_length
        body = BytesIO(data[ci.chunk_start_offset + 9:end])
        records = breakup_chunk(Chunk.read(ReadDataStream(body)), validate_crc=True)
        out.append((ci.chunk_start_offset, end,
                    [(topics[r.channel_id], r.log_time, r.publish_time, bytes(r.data), r.sequence)
                     for r in records if type(r).__name__ == "Message"]))
    assert sum(len(c[2]) for c in out) == summary.statistics.message_count
    return out, summary


@pytest.fixture(scope="module")
def ours(tmp_path_factory):
    """A bag of our writer with 8 KiB chunks (compressed to less than the 4 KiB block, so a duplicated block
    can hold a whole chunk)."""
    messages = list(contract_messages(random_episodes(12, 5)))
    bag = write_ours(tmp_path_factory.mktemp("damage") / "run", messages, chunk_size=8 * 1024)
    return bag / "run_0.mcap"


def damaged_copy(data: bytes, mode: str, at: int):
    """The damaged bytes, and which original chunks (start, end) the damage costs."""
    if mode == "flip":  # 10 bytes inverted
        out = bytearray(data)
        out[at:at + 10] = bytes(b ^ 0xFF for b in out[at:at + 10])
        return bytes(out), lambda s, e: s < at + 10 and e > at
    if mode == "zero":  # a 4 KiB block zeroed (cut at the file's end)
        out = bytearray(data)
        out[at:at + BLOCK] = bytes(len(out[at:at + BLOCK]))
        return bytes(out), lambda s, e: s < at + BLOCK and e > at
    if mode == "truncate":
        return data[:at], lambda s, e: e > at
    if mode == "duplicate":  # the 4 KiB before ``at`` written twice: every later offset shifts
        out = data[:at] + data[at - BLOCK:]
        # a chunk survives unless it starts before the copied block and ends after it (then neither copy of
        # it is whole); a chunk inside the block is read once, its second copy skipped
        return out, lambda s, e: s < at - BLOCK and e > at
    raise ValueError(mode)


def positions(chunks, summary_start, size):
    """Where the damage goes: inside the first chunk, a middle one, the last one, and the summary."""
    def inside(c):
        return (c[0] + c[1]) // 2

    return {"first": inside(chunks[0]), "middle": inside(chunks[len(chunks) // 2]),
            "last": inside(chunks[-1]), "summary": (summary_start + size) // 2}


@pytest.mark.parametrize("bag", ["push_sampling", "ours"])
def test_a_damaged_chunk_costs_only_its_own_messages(bag, ours, tmp_path, reliability):
    src = SAMPLE if bag == "push_sampling" else ours
    data = src.read_bytes()
    chunks, summary = chunks_of(src)
    assert len(chunks) >= 8
    footer = Footer.read(ReadDataStream(BytesIO(data[-28:-8])))  # the footer's fields, before the magic
    everything = [m for c in chunks for m in c[2]]
    assert [key(m) for m in BagReader(src).messages()] == everything
    copies = 0
    for mode in ("flip", "zero", "truncate", "duplicate"):
        for where, at in positions(chunks, footer.summary_start, len(data)).items():
            if mode == "duplicate":
                at = max(at, len(data[:BLOCK]))
            damaged, costs = damaged_copy(data, mode, at)
            file = tmp_path / f"{mode}_{where}.mcap"
            file.write_bytes(damaged)
            lost_chunks = [c for c in chunks if costs(c[0], c[1])]
            expected = [m for c in chunks if not costs(c[0], c[1]) for m in c[2]]
            reader = BagReader(file)
            got = [key(m) for m in reader.messages()]
            (rec,) = reader.recovery
            what = f"{bag} {mode} at {where} (byte {at}): {rec.describe()}"
            assert got == expected, what  # exactly the undamaged chunks' messages, byte for byte, in order
            assert rec.messages == len(expected) and rec.chunks == len(chunks) - len(lost_chunks), what
            assert rec.problem, what
            assert where != "summary" or mode == "duplicate" or not lost_chunks, what
            lost = sum(len(c[2]) for c in lost_chunks)
            if all(d.lost is not None for d in rec.damage):  # the chunk index said: the count is exact
                assert sum(d.lost for d in rec.damage) == lost, what
            else:
                assert "unknown messages lost" in rec.problem, what
            for d in rec.damage:  # each range named with its bytes and what it cost
                assert f"bytes {d.start}-{d.end} damaged" in rec.describe()
            summary_intact = at + (BLOCK if mode == "zero" else 10) <= footer.summary_start
            if mode == "flip" and summary_intact:  # the chunk index says what was lost
                assert all(d.lost is not None for d in rec.damage) and lost > 0, what
            copies += 1
    reliability("a damaged bag file", copies, copies,
                "10 flipped bytes, a zeroed 4 KiB block, a truncation, a duplicated 4 KiB block, each in "
                "the first, a middle and the last chunk and in the summary: every message of the undamaged "
                "chunks read back, in order, each damaged range named with its bytes and what it cost")


def killed_bag(folder: Path, messages, cut: int | None = None):
    """A bag whose writer is never closed (its process died): flushed chunks only, then ``cut`` bytes."""
    writer = BagWriter(folder, chunk_size=4 * 1024)
    channels = {}
    for i, (topic, type_name, msg) in enumerate(messages):
        if topic not in channels:
            channels[topic] = writer.add_topic(topic, type_name, [STEP_QOS])
        writer.write(channels[topic], serialize_message(msg), 1000 + i, 500 + i)
    stats = writer.stats  # the OS holds what was flushed; the open chunk dies with the process
    if cut is not None:
        with open(writer.file, "r+b") as f:
            f.truncate(cut)
    return writer.file, stats


def test_killed_bag_is_reindexed_so_every_reader_opens_it(tmp_path):
    with BagWriter(tmp_path / "fresh") as fresh:  # metadata.yaml from the start: a bag before any chunk
        assert read_metadata(fresh.path)["message_count"] == 0
    msgs = list(contract_messages(random_episodes(8, 7)))
    mcap_file, stats = killed_bag(tmp_path / "killed", msgs)
    size = mcap_file.stat().st_size
    # metadata.yaml lists what the flushed chunks hold: the file is a rosbag2 bag without its summary
    info = read_metadata(tmp_path / "killed")
    assert info["message_count"] == stats.messages > 0 and stats.chunks >= 5
    for cut in (size, size - 100, stats.bytes - 5000):  # killed at a chunk's end, in one, in an earlier one
        bag = tmp_path / f"cut_{cut}"
        bag.mkdir()
        (bag / mcap_file.name).write_bytes(mcap_file.read_bytes()[:cut])
        shutil.copy(tmp_path / "killed" / "metadata.yaml", bag)
        before = {p.name: p.read_bytes() for p in bag.iterdir()}
        ours_before = BagReader(bag)
        recovered = [key(m) for m in ours_before.messages()]
        assert len(recovered) > 0 and not ours_before.complete
        assert mpr_bag(["reindex", str(bag)]) == 0
        out = bag.with_name(bag.name + ".reindexed")
        assert {p.name: p.read_bytes() for p in bag.iterdir()} == before  # the original is kept
        with open(out / mcap_file.name, "rb") as f:
            reader = make_reader(f)
            assert reader.get_summary() is not None
            assert [(c.topic, m.log_time, m.publish_time, m.data, m.sequence)
                    for _, c, m in reader.iter_messages(log_time_order=False)] == recovered
        with open(out / mcap_file.name, "rb") as f:  # every CRC and record of the copy
            assert sum(type(r).__name__ == "Message"
                       for r in StreamReader(f, validate_crcs=True).records) == len(recovered)
        with RosbagsReader(out) as rb:
            assert rb.message_count == len(recovered)
            assert [(c.topic, t, bytes(raw)) for c, t, raw in rb.messages()] == [
                (m[0], m[1], m[3]) for m in sorted(recovered, key=lambda m: m[1])]
        again = BagReader(out)
        assert [key(m) for m in again.messages()] == recovered and again.complete, again.describe()
        assert read_metadata(out)["message_count"] == len(recovered)
    # --in-place: the repaired files take the originals' place
    bag = tmp_path / f"cut_{size - 100}"
    shutil.rmtree(bag.with_name(bag.name + ".reindexed"))
    recovered = [key(m) for m in BagReader(bag).messages()]
    path, _ = reindex(bag, in_place=True)
    assert path == bag and not bag.with_name(bag.name + ".reindexing").exists()
    assert BagReader(bag).complete and [key(m) for m in BagReader(bag).messages()] == recovered


def test_mpr_bag_info_prints_what_ros2_bag_info_does(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "msg_bridge.bag.cli", "info", str(SAMPLE.parent)],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    fields = {line.split(":", 1)[0]: line.split(":", 1)[1].strip() for line in lines if line[:1].strip()}
    assert fields["Files"] == "push_sampling_0.mcap" and fields["Storage id"] == "mcap"
    assert fields["ROS Distro"] == "jazzy" and fields["Messages"] == "15600"
    assert fields["Duration"] == "10.034479799s"
    assert fields["Start"].endswith("(1797216928.909148265)")
    assert "Topic: /mpr/observation | Type: std_msgs/msg/Float64MultiArray | Count: 5200 | " \
           "Serialization Format: cdr" in proc.stdout
    assert sum("Topic: " in line for line in lines) == 4
    # a killed bag: the counts of a full read, and what is missing
    mcap_file, _ = killed_bag(tmp_path / "killed", list(contract_messages(random_episodes(3, 1))), cut=9000)
    out = subprocess.run([sys.executable, "-m", "msg_bridge.bag.cli", "info", str(mcap_file.parent)],
                         capture_output=True, text=True, timeout=60).stdout
    n = sum(1 for _ in BagReader(mcap_file).messages())
    assert f"Messages:          {n}\n" in out and "Recovery:" in out and "damaged" in out
    bad = subprocess.run([sys.executable, "-m", "msg_bridge.bag.cli", "reindex", str(tmp_path / "nothing")],
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 1 and "no such bag" in bad.stderr
