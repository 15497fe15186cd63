"""mpr_bag: what ``ros2 bag info`` and ``ros2 bag reindex`` do, for the bags of msg_bridge.bag (any rosbag2
MCAP bag) on a machine without rosbag2.

    mpr_bag info bags/push_sampling               # files, size, storage, duration, start/end, topics
    mpr_bag reindex bags/run1                     # a killed writer's bag -> bags/run1.reindexed/
    mpr_bag reindex bags/run1 --in-place          # the repaired files replace the originals

``info`` reads the files' summaries (statistics, channels) when every file has one, else the whole bag, and
adds a line per damaged or unfinished file. ``reindex`` copies every record the reader (reader.FileScan)
reads whole, chunks as they are, drops the damaged ranges and any old index, and writes what a writer
writes on close: message indexes after each chunk, the ``rosbag2`` metadata record, the summary (schemas,
channels, statistics, chunk index), the footer, and metadata.yaml; so rosbags, the mcap library's indexed
reader and Foxglove's readers open the copy, holding every message our reader recovers. Attachments (rosbag2
writes none) are not carried over.
"""
from __future__ import annotations

import argparse
import mmap
import os
import shutil
import struct
import sys
import time
import zlib
from pathlib import Path

from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Chunk, ChunkIndex, Header, Metadata, MetadataIndex
from mcap.writer import MCAP0_MAGIC

from msg_bridge.bag import metadata as meta
from msg_bridge.bag.reader import BagReader, FileScan, Recovery, bag_files, parse_record
from msg_bridge.bag.writer import PROFILE, message_index, summary_tail
from msg_bridge.errors import BagError

_HEAD = struct.Struct("<BQ")
_MESSAGE_KEY = struct.Struct("<HIQ")  # channel id, sequence, log_time: the head of a message record's body


# --- info -------------------------------------------------------------------------------------

def _size(n: int) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:.1f} {unit}" if unit != "B" else f"{n} B"
        n /= 1024


def _time(ns: int) -> str:
    """rosbag2's format: local date and time to the nanosecond, then seconds since the epoch."""
    sec, nsec = divmod(ns, 10 ** 9)
    return f"{time.strftime('%b %e %Y %H:%M:%S', time.localtime(sec))}.{nsec:09d} ({sec}.{nsec:09d})"


def _span(files: list[Path]) -> tuple[int, int] | None:
    """(first, last) log time of the messages from the files' statistics; None when a file has none."""
    starts, ends = [], []
    for file in files:
        try:
            with open(file, "rb") as f:
                stats = make_reader(f).get_summary().statistics
        except Exception:  # no footer or a damaged summary: the times come from a full read
            return None
        if stats is None:
            return None
        if stats.message_count:
            starts.append(stats.message_start_time)
            ends.append(stats.message_end_time)
    return (min(starts), max(ends)) if starts else (0, 0)


def info(path) -> str:
    """``ros2 bag info``'s text for a bag (a directory or one .mcap file)."""
    reader = BagReader(path)
    span = _span(reader.files)
    if span is None:
        first, last = 2 ** 63, 0
        for m in reader.messages():
            first, last = min(first, m.log_time), max(last, m.log_time)
        span = (first, last) if last else (0, 0)
    topics = reader.topics
    distro = (reader.metadata or {}).get("ros_distro", "")
    lines = [("Files", [f.name for f in reader.files]),
             ("Bag size", [_size(sum(f.stat().st_size for f in reader.files))]),
             ("Storage id", ["mcap"]), ("ROS Distro", [distro or "unknown"]),
             ("Duration", [f"{(span[1] - span[0]) / 1e9:.9f}s"]),
             ("Start", [_time(span[0])]), ("End", [_time(span[1])]),
             ("Messages", [str(sum(t.message_count for t in topics.values()))]),
             ("Topic information", [f"Topic: {t.name} | Type: {t.type} | Count: {t.message_count} | "
                                    f"Serialization Format: {t.message_encoding}" for t in topics.values()]),
             ("Service", ["0"])]
    problems = [r.describe() for r in reader.recovery if r.problem]
    if problems:
        lines.append(("Recovery", problems))
    out = []
    for key, values in lines:
        for i, v in enumerate(values or [""]):
            out.append(f"{(key + ':') if i == 0 else '':<19}{v}".rstrip())
    return "\n".join(out)


# --- reindex ----------------------------------------------------------------------------------

class _Out:
    """The repaired file being written, with the offsets its index needs."""

    def __init__(self, path: Path):
        self.file = open(path, "xb")
        self.offset = 0

    def write(self, data: bytes) -> int:
        self.file.write(data)
        self.offset += len(data)
        return len(data)


def _chunk_index(out: _Out, record: bytes, chunk: Chunk, data: bytes, counts: dict[int, int]) -> ChunkIndex:
    """Write a chunk record and message indexes of its messages (offsets into ``data``, its records)."""
    start = out.offset
    out.write(record)
    index: dict[int, list[tuple[int, int]]] = {}
    pos = 0
    while pos < len(data):
        opcode, length = _HEAD.unpack_from(data, pos)
        if opcode == Opcode.MESSAGE:
            cid, _, log_time = _MESSAGE_KEY.unpack_from(data, pos + 9)
            index.setdefault(cid, []).append((log_time, pos))
            counts[cid] = counts.get(cid, 0) + 1
        pos += 9 + length
    offsets = {}
    for cid, records in index.items():
        offsets[cid] = out.offset
        out.write(message_index(cid, records))
    return ChunkIndex(message_start_time=chunk.message_start_time, message_end_time=chunk.message_end_time,
                      chunk_start_offset=start, chunk_length=len(record), message_index_offsets=offsets,
                      message_index_length=out.offset - start - len(record), compression=chunk.compression,
                      compressed_size=len(chunk.data), uncompressed_size=chunk.uncompressed_size)


def _loose_chunk(messages: bytearray) -> tuple[bytes, Chunk]:
    """Messages written outside chunks, gathered in one uncompressed chunk (indexed readers read chunks)."""
    times = [_MESSAGE_KEY.unpack_from(messages, pos + 9)[2] for pos in _record_starts(messages)]
    chunk = Chunk(compression="", data=bytes(messages), message_start_time=min(times),
                  message_end_time=max(times), uncompressed_crc=zlib.crc32(messages),
                  uncompressed_size=len(messages))
    builder = RecordBuilder()
    chunk.write(builder)
    return builder.end(), chunk


def _record_starts(data) -> list[int]:
    starts, pos = [], 0
    while pos < len(data):
        starts.append(pos)
        pos += 9 + _HEAD.unpack_from(data, pos)[1]
    return starts


def _repair(src: Path, dst: Path, table: dict, custom_data) -> tuple[dict, Recovery, list[meta.TopicRecord]]:
    """Write the repaired copy of one file; returns its metadata.yaml file entry, how it was read, and its
    topics with their counts."""
    rec = Recovery(src)
    out = _Out(dst)
    counts: dict[int, int] = {}
    indexes: list[ChunkIndex] = []
    metadata: list[MetadataIndex] = []
    loose = bytearray()

    def flush_loose():
        if loose:
            record, chunk = _loose_chunk(loose)
            indexes.append(_chunk_index(out, record, chunk, chunk.data, counts))
            loose.clear()

    with open(src, "rb") as f, mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as mm, out.file:
        scan = FileScan(mm, rec, None, table)
        out.write(MCAP0_MAGIC)
        for r in scan.records():
            if r.opcode == Opcode.MESSAGE:
                loose += r.data
                continue
            flush_loose()
            if out.offset == len(MCAP0_MAGIC):  # a file starts with a header: the old one, or a new one
                if r.opcode == Opcode.HEADER:
                    out.write(mm[r.offset:r.end])
                    continue
                builder = RecordBuilder()
                Header(profile=PROFILE, library="mpr_ros msg_bridge.bag (mpr_bag reindex)").write(builder)
                out.write(builder.end())
            if r.opcode == Opcode.CHUNK:
                indexes.append(_chunk_index(out, mm[r.offset:r.end], parse_record(Chunk, r.body), r.data,
                                            counts))
            elif r.opcode in (Opcode.SCHEMA, Opcode.CHANNEL):
                out.write(mm[r.offset:r.end])
            elif r.opcode == Opcode.METADATA:
                name = parse_record(Metadata, r.body).name
                if name != "rosbag2":  # the writer's own record is written anew with the summary
                    metadata.append(MetadataIndex(offset=out.offset, length=out.write(mm[r.offset:r.end]),
                                                  name=name))
        flush_loose()
        channels = {cid: c for cid, (_, _, c) in scan.channels.items()}
        topics = [meta.TopicRecord(c.topic, scan.channels[cid][1],
                                   meta.parse_qos_yaml(c.metadata.get("offered_qos_profiles", "")),
                                   c.metadata.get("topic_type_hash", ""), counts.get(cid, 0),
                                   c.message_encoding) for cid, c in channels.items()]
        count = sum(counts.values())
        start = min(c.message_start_time for c in indexes) if count else 0
        end = max(c.message_end_time for c in indexes) if count else 0
        entry = {"path": dst.name, "start_ns": start, "end_ns": end, "message_count": count}
        out.write(summary_tail(out.offset, meta.metadata_dict([entry], topics, start, end, custom_data),
                               list(scan.schemas.values()), list(channels.values()),
                               {cid: counts.get(cid, 0) for cid in channels}, indexes, len(metadata),
                               metadata))
        out.file.flush()
        os.fsync(out.file.fileno())
    return entry, rec, topics


def reindex(path, out=None, in_place: bool = False) -> tuple[Path, list[Recovery]]:
    """Repair a bag (a directory or one .mcap file); returns where the repaired bag is and how each file was
    read. The copy goes to ``out`` (default ``<bag>.reindexed``), which must not exist; ``in_place`` writes
    it beside the bag and then moves its files over the originals."""
    path = Path(path)
    files, old = bag_files(path)
    BagReader(path)  # the same checks of each file (an MCAP file, not empty) as a read makes
    if in_place and out is not None:
        raise BagError("reindex takes an output folder or --in-place, not both")
    suffix = ".reindexing" if in_place else ".reindexed"
    target = Path(out) if out is not None else path.with_name(path.name + suffix)
    if target.exists():
        raise BagError(f"{target} exists; reindex writes over nothing: remove it or name another output")
    target.mkdir(parents=True)
    table: dict = {}
    entries, recovery, topics = [], [], {}
    for file in files:
        entry, rec, file_topics = _repair(file, target / file.name, table, (old or {}).get("custom_data"))
        entries.append(entry)
        recovery.append(rec)
        for t in file_topics:
            if t.name in topics:
                topics[t.name].message_count += t.message_count
            else:
                topics[t.name] = t
    counted = [e for e in entries if e["message_count"]]
    start = min((e["start_ns"] for e in counted), default=0)
    end = max((e["end_ns"] for e in counted), default=0)
    info = meta.metadata_dict(entries, list(topics.values()), start, end, (old or {}).get("custom_data"))
    if path.is_file():
        if in_place:
            os.replace(target / path.name, path)
            shutil.rmtree(target)
            return path, recovery
        meta.write_metadata(target, info)
        return target, recovery
    meta.write_metadata(target, info)
    if not in_place:
        return target, recovery
    for file in files:
        os.replace(target / file.name, file)
    os.replace(target / meta.METADATA_FILE, path / meta.METADATA_FILE)
    shutil.rmtree(target)
    return path, recovery


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="mpr_bag", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("info", help="what a bag holds (ros2 bag info)")
    p.add_argument("bag", type=Path)
    p = sub.add_parser("reindex", help="summary, footer and metadata.yaml for a bag whose writer died")
    p.add_argument("bag", type=Path)
    p.add_argument("-o", "--output", type=Path, help="the repaired bag (default BAG.reindexed)")
    p.add_argument("--in-place", action="store_true", help="replace the bag's files by the repaired ones")
    args = parser.parse_args(argv)
    try:
        if args.command == "info":
            print(info(args.bag))
            return 0
        target, recovery = reindex(args.bag, args.output, args.in_place)
    except BagError as e:
        print(f"mpr_bag: {e}", file=sys.stderr)
        return 1
    for r in recovery:
        print(r.describe())
    print(f"reindexed: {target} ({sum(r.messages for r in recovery)} messages)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
