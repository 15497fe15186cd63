"""Bag write and read throughput: our msg_bridge.bag against mcap-ros2-support and rosbags, in one run.

The messages are those of bags/push_test (every topic of the graph: Float64MultiArray, DiagnosticStatus,
DiagnosticArray, Clock), repeated to ``--messages``; every writer writes the same messages with the same
time stamps to its own MCAP file on the same disk, zstd chunks unless named otherwise. Each library gets the
messages in its own form, made before the clock starts.

Write rows
- raw: serialized CDR bytes in (what a recorder has): ours ``BagWriter.write`` vs rosbags
  ``Writer.write`` (which takes bytes; its MCAP chunks are uncompressed, so ours runs uncompressed too in
  that row) and vs the mcap library's ``Writer.add_message`` (the writer mcap-ros2-support wraps).
- messages: message objects in: ours ``write_message`` (rclpy serialization) vs mcap-ros2-support
  ``write_message`` (its Python CDR encoder, dicts in) vs rosbags (``serialize_cdr`` + ``write``).
Read rows, all on the file our writer wrote: raw bytes (ours ``BagReader.messages`` vs the mcap library's
``iter_messages`` and rosbags' ``AnyReader.messages``), decoded messages (ours ``decoded`` with rclpy vs
mcap-ros2-support ``read_ros2_messages`` and rosbags ``deserialize``), and the per-step topics
(Float64MultiArray) decoded to arrays, what training reads: ours ``unpack_step_cdr`` on the raw bytes (the
contract's checks included) vs rosbags ``deserialize`` (its ``.data`` is a numpy array).

msgs/s = messages / seconds; MB/s = the messages' serialized bytes / seconds (1 MB = 1e6 bytes); ratio = ours
/ peer (goal >= 1.0). The best of ``--repeats`` runs of each, interleaved.

Usage: python bench/bag_throughput.py [--messages 60000] [--repeats 3] [--out results/bench_bag.csv]
"""
import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

from results_csv import append_rows  # bench/, this script's folder

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
SOURCE = REPO / "bags" / "push_test"


def plain(value):
    """An rclpy message as nested dicts and lists (mcap-ros2-support's writer takes those)."""
    if hasattr(value, "get_fields_and_field_types"):
        return {k: plain(getattr(value, k)) for k in value.get_fields_and_field_types()}
    if isinstance(value, (list, tuple)) or type(value).__name__ in ("array", "ndarray"):
        return [plain(x) for x in value]
    if isinstance(value, bytes) and len(value) == 1:
        return value[0]
    return value


def load(n):
    """n messages of bags/push_test in each library's form: (topic, type, log_time, publish_time, bytes,
    rclpy message, dict, rosbags message)."""
    from msg_bridge.bag import BagReader
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    base = [(m.topic, m.type, m.log_time, m.publish_time, m.data, msg) for m, msg in
            BagReader(SOURCE).decoded()]
    span = base[-1][2] - base[0][2] + 1
    out = []
    for i in range(n):
        topic, type_name, log, pub, data, msg = base[i % len(base)]
        shift = (i // len(base)) * span
        out.append((topic, type_name, log + shift, pub + shift, data, msg, plain(msg),
                    store.deserialize_cdr(data, type_name)))
    return out, store


def qos_of(topic):
    from msg_bridge.qos import topic_qos
    return topic_qos(topic)


def write_ours(msgs, path, mode, compression="zstd"):
    from msg_bridge.bag import BagWriter

    t0 = time.perf_counter()
    with BagWriter(path, compression=compression) as bag:
        ch = {}
        for topic, type_name, log, pub, data, msg, _, _ in msgs:
            c = ch.get(topic)
            if c is None:
                c = ch[topic] = bag.add_topic(topic, type_name, [qos_of(topic)])
            if mode == "raw":
                bag.write(c, data, log, pub)
            else:
                bag.write_message(c, msg, log, pub)
    return time.perf_counter() - t0


def write_rosbags(msgs, store, path, mode):
    from msg_bridge.bag.metadata import qos_dict
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.rosbag2.metadata import parse_qos

    t0 = time.perf_counter()
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as bag:
        ch = {}
        for topic, type_name, log, _, data, _, _, theirs in msgs:
            c = ch.get(topic)
            if c is None:
                c = ch[topic] = bag.add_connection(topic, type_name, typestore=store,
                                                   offered_qos_profiles=parse_qos([qos_dict(qos_of(topic))]))
            bag.write(c, log, data if mode == "raw" else store.serialize_cdr(theirs, type_name))
    return time.perf_counter() - t0


def write_mcap_library(msgs, path):
    from mcap.writer import Writer
    from msg_bridge.bag.schema import message_definition

    t0 = time.perf_counter()
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="ros2")
        schemas, ch = {}, {}
        for topic, type_name, log, pub, data, _, _, _ in msgs:
            c = ch.get(topic)
            if c is None:
                if type_name not in schemas:
                    schemas[type_name] = w.register_schema(type_name, "ros2msg",
                                                           message_definition(type_name).encode())
                c = ch[topic] = w.register_channel(topic, "cdr", schemas[type_name])
            w.add_message(c, log, data, pub)
        w.finish()
    return time.perf_counter() - t0


def write_mcap_ros2(msgs, path):
    from mcap_ros2.writer import Writer
    from msg_bridge.bag.schema import message_definition

    t0 = time.perf_counter()
    with open(path, "wb") as f:
        w = Writer(f)
        schemas = {}
        for topic, type_name, log, pub, _, _, as_dict, _ in msgs:
            s = schemas.get(type_name)
            if s is None:
                s = schemas[type_name] = w.register_msgdef(type_name, message_definition(type_name))
            w.write_message(topic, s, as_dict, log, pub)
        w.finish()
    return time.perf_counter() - t0


def read_ours(path, decoded):
    from msg_bridge.bag import BagReader

    t0 = time.perf_counter()
    n = sum(1 for _ in (BagReader(path).decoded() if decoded else BagReader(path).messages()))
    return time.perf_counter() - t0, n


def read_mcap(path, decoded):
    from mcap.reader import make_reader
    from mcap_ros2.reader import read_ros2_messages

    t0 = time.perf_counter()
    with open(path, "rb") as f:
        if decoded:
            n = sum(1 for _ in read_ros2_messages(f))
        else:
            n = sum(1 for _ in make_reader(f).iter_messages())
    return time.perf_counter() - t0, n


def read_ours_steps(path):
    from msg_bridge.bag import BagReader
    from msg_bridge.contract import unpack_step_cdr

    t0 = time.perf_counter()
    reader = BagReader(path)
    topics = [t for t, info in reader.topics.items() if info.type.endswith("Float64MultiArray")]
    n = sum(unpack_step_cdr(m.data).values.size > 0 for m in reader.messages(topics))
    return time.perf_counter() - t0, n


def read_rosbags_steps(path, store):
    from rosbags.highlevel import AnyReader

    t0 = time.perf_counter()
    n = 0
    with AnyReader([path], default_typestore=store) as reader:
        conns = [c for c in reader.connections if c.msgtype.endswith("Float64MultiArray")]
        for conn, _, raw in reader.messages(connections=conns):
            n += reader.deserialize(raw, conn.msgtype).data.size > 0
    return time.perf_counter() - t0, n


def read_rosbags(path, store, decoded):
    from rosbags.highlevel import AnyReader

    t0 = time.perf_counter()
    n = 0
    with AnyReader([path], default_typestore=store) as reader:
        for conn, _, raw in reader.messages():
            if decoded:
                reader.deserialize(raw, conn.msgtype)
            n += 1
    return time.perf_counter() - t0, n


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--messages", type=int, default=60000)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--out", type=Path, help="append the rows to this CSV")
    args = p.parse_args(argv)
    msgs, store = load(args.messages)
    n = len(msgs)
    payload = sum(len(m[4]) for m in msgs)
    tmp = Path(tempfile.mkdtemp(prefix="bag_bench_"))
    runs = {}

    try:
        for r in range(args.repeats):  # interleaved, so a busy moment hurts every writer alike
            for name, fn in (
                    ("ours raw none", lambda d: write_ours(msgs, d, "raw", "none")),
                    ("ours raw zstd", lambda d: write_ours(msgs, d, "raw")),
                    ("rosbags raw", lambda d: write_rosbags(msgs, store, d, "raw")),
                    ("mcap raw zstd", lambda d: write_mcap_library(msgs, Path(f"{d}.mcap"))),
                    ("ours msg zstd", lambda d: write_ours(msgs, d, "msg")),
                    ("mcap-ros2 msg zstd", lambda d: write_mcap_ros2(msgs, Path(f"{d}.mcap"))),
                    ("rosbags msg", lambda d: write_rosbags(msgs, store, d, "msg"))):
                t = fn(tmp / f"{name.replace(' ', '_')}_{r}")
                runs[name] = min(runs.get(name, t), t)
        bag = tmp / "ours_raw_zstd_0"
        mcap_file = bag / "ours_raw_zstd_0_0.mcap"
        reads, counts = {}, {}
        for r in range(args.repeats):
            for name, fn in (("ours read raw", lambda: read_ours(bag, False)),
                             ("mcap read raw", lambda: read_mcap(mcap_file, False)),
                             ("rosbags read raw", lambda: read_rosbags(bag, store, False)),
                             ("ours read decoded", lambda: read_ours(bag, True)),
                             ("mcap-ros2 read decoded", lambda: read_mcap(mcap_file, True)),
                             ("rosbags read decoded", lambda: read_rosbags(bag, store, True)),
                             ("ours read steps", lambda: read_ours_steps(bag)),
                             ("rosbags read steps", lambda: read_rosbags_steps(bag, store))):
                t, count = fn()
                counts[name] = count
                assert count == n or "steps" in name, (name, count, n)
                reads[name] = min(reads.get(name, t), t)
        assert counts["ours read steps"] == counts["rosbags read steps"], counts
        runs.update(reads)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)

    comparisons = [
        ("write raw bytes", "ours raw none", "rosbags raw"),
        ("write raw bytes", "ours raw zstd", "mcap raw zstd"),
        ("write messages", "ours msg zstd", "mcap-ros2 msg zstd"),
        ("write messages", "ours msg zstd", "rosbags msg"),
        ("read raw bytes", "ours read raw", "mcap read raw"),
        ("read raw bytes", "ours read raw", "rosbags read raw"),
        ("read decoded", "ours read decoded", "mcap-ros2 read decoded"),
        ("read decoded", "ours read decoded", "rosbags read decoded"),
        ("read step arrays", "ours read steps", "rosbags read steps"),
    ]
    rows = []
    step_payload = sum(len(m[4]) for m in msgs if m[1].endswith("Float64MultiArray"))
    for what, ours, peer in comparisons:
        count, size = (counts[ours], step_payload) if what == "read step arrays" else (n, payload)
        row = {"what": what, "ours": ours, "peer": peer, "messages": count,
               "ours_msgs_s": round(count / runs[ours]), "peer_msgs_s": round(count / runs[peer]),
               "ours_MB_s": round(size / runs[ours] / 1e6, 2),
               "peer_MB_s": round(size / runs[peer] / 1e6, 2),
               "ratio": round(runs[peer] / runs[ours], 2)}
        rows.append(row)
        print(f"{what:16s} {ours:18s} {row['ours_msgs_s']:>9,} msg/s {row['ours_MB_s']:>7.2f} MB/s  vs "
              f"{peer:22s} {row['peer_msgs_s']:>9,} msg/s {row['peer_MB_s']:>7.2f} MB/s: {row['ratio']:.2f}x")
    if args.out:
        append_rows(args.out, rows)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
