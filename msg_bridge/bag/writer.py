"""BagWriter: rosbag2's Jazzy layout, a directory with ``<name>_0.mcap`` and metadata.yaml.

    with BagWriter("bags/run1") as bag:
        ch = bag.add_topic("/mpr/observation", "std_msgs/msg/Float64MultiArray", [STEP_QOS])
        bag.write(ch, serialized_bytes, log_time=received_ns, publish_time=sent_ns)   # raw, as recorded
        bag.write_message(ch, msg)                                                     # rclpy serializes

The MCAP file: profile ``ros2``; one ``ros2msg`` schema per type, built from the installed .msg files with
their dependencies (schema.py); channels with message encoding ``cdr`` and the metadata rosbag2 writes
(``offered_qos_profiles`` YAML, ``topic_type_hash``); messages in chunks, each followed by its message
indexes; on close a ``rosbag2`` metadata record, the summary (schemas, channels, statistics, chunk and
metadata indexes, summary offsets) and the footer (``summary_tail``), then metadata.yaml.

Crash safety: a chunk is closed, written and handed to the OS (``flush``) once it holds ``chunk_size`` bytes
or its first message is ``flush_interval`` seconds old (checked at each write, and by ``maybe_flush`` from a
timer), so a killed writer loses at most the chunk in progress. Schemas and channels go to the file, outside
chunks, when they are added. metadata.yaml is written (atomically) at open and after every flush, listing
what the file then holds, so a killed writer's bag directory is a rosbag2 bag whose file lacks only its
summary: the reader (reader.py) recovers it up to its last whole record, and ``mpr_bag reindex`` (cli.py)
writes the summary and footer that other tools need.

Speed: messages are appended to the chunk with one precompiled ``struct`` per message (the mcap library's
writer builds a record object per message); every other record is the mcap library's own record class.
test_bag.py reads our files with the mcap library (CRCs checked), rosbags and Foxglove's TypeScript reader.
"""
from __future__ import annotations

import contextlib
import functools
import os
import shutil
import struct
import time
import zlib
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (Channel, Chunk, ChunkIndex, DataEnd, Footer, Header, Metadata, MetadataIndex,
                          Schema, Statistics, SummaryOffset)
from mcap.writer import MCAP0_MAGIC, __version__ as MCAP_VERSION

from msg_bridge.bag import metadata as meta
from msg_bridge.bag.schema import full_type, message_definition, type_hash
from msg_bridge.errors import BagError

PROFILE = "ros2"
SCHEMA_ENCODING = "ros2msg"
MESSAGE_ENCODING = "cdr"
DEFAULT_CHUNK_SIZE = 768 * 1024
"""Bytes per chunk before it is flushed: the mcap C++ writer's default, which rosbag2 uses."""
DEFAULT_FLUSH_INTERVAL = 1.0
"""Seconds a chunk may stay open: a crash loses at most about this much of a slow stream."""
COMPRESSIONS = ("zstd", "lz4", "none")
_MESSAGE = struct.Struct("<BQHIQQ")  # opcode, record length, channel id, sequence, log_time, publish_time
_MESSAGE_FIXED = 22  # channel id + sequence + log_time + publish_time


def message_index(channel_id: int, records: list[tuple[int, int]]) -> bytes:
    """A Message Index record (opcode, length, channel id, (log_time, offset) pairs) in one struct call:
    the mcap library's MessageIndex.write takes most of a flush otherwise. Same bytes (test_bag.py)."""
    n = len(records)
    return struct.pack(f"<BQHI{2 * n}Q", Opcode.MESSAGE_INDEX, 6 + 16 * n, channel_id, 16 * n,
                       *[x for pair in records for x in pair])


def _compressor(compression: str) -> tuple[str, Callable[[bytes], bytes]]:
    if compression == "zstd":
        import zstandard

        return "zstd", zstandard.ZstdCompressor().compress
    if compression == "lz4":
        import lz4.frame

        return "lz4", lz4.frame.compress
    if compression == "none":
        return "", bytes
    raise BagError(f"compression must be one of {COMPRESSIONS}, got {compression!r}")


@dataclass
class WriterStats:
    """What a writer has handed to the OS so far (a killed writer's file holds at least this)."""

    chunks: int = 0
    messages: int = 0
    bytes: int = 0


@functools.cache
def _serializer():
    """rclpy's serialize_message, imported on the first message written (raw bytes need no rclpy); an
    import statement per message cost 7% of write_message."""
    from rclpy.serialization import serialize_message
    return serialize_message


class BagWriter:
    """Writes one rosbag2-layout bag; refuses to write into an existing file or non-empty directory."""

    def __init__(self, path, chunk_size: int = DEFAULT_CHUNK_SIZE,
                 flush_interval: float = DEFAULT_FLUSH_INTERVAL, compression: str = "zstd",
                 custom_data: dict[str, str] | None = None,
                 on_flush: Callable[[WriterStats], None] | None = None, append: bool = False):
        if chunk_size < 1 or not flush_interval > 0:
            raise BagError(f"chunk_size must be >= 1 and flush_interval > 0, got {chunk_size}, "
                           f"{flush_interval}")
        self.path = Path(path).absolute()
        started = self.path.exists() and (not self.path.is_dir() or any(self.path.iterdir()))
        if started and not append:
            raise BagError(f"{self.path} already exists and is not an empty directory; a bag is never "
                           f"written over: choose a new name")
        self._earlier_files, self._earlier_topics = _earlier(self.path) if started else ([], [])
        self.compression, self._compress = _compressor(compression)
        self.chunk_size = int(chunk_size)
        self.flush_interval = float(flush_interval)
        self.custom_data = dict(custom_data or {})
        self.on_flush = on_flush
        self.path.mkdir(parents=True, exist_ok=True)
        self.file = self.path / f"{self.path.name}_{len(self._earlier_files)}.mcap"
        # unbuffered: after a failed write (a full disk) no buffered bytes are left to land later
        self._file = open(self.file, "xb", buffering=0)
        self._offset = 0
        self._schemas: dict[str, Schema] = {}
        self._channels: dict[int, Channel] = {}
        self._topics: dict[int, meta.TopicRecord] = {}
        self._counts: dict[int, int] = {}
        self._flushed: dict[int, int] = {}
        self._chunk = bytearray()
        self._index: dict[int, list] = defaultdict(list)
        self._chunk_start = self._chunk_end = 0
        self._chunk_opened = 0.0
        self._chunk_indexes: list[ChunkIndex] = []
        self._chunk_counts: list[dict[int, int]] = []  # each chunk's messages per channel
        self._start = 2 ** 63
        self._end = 0
        self.stats = WriterStats()
        self.closed = False
        self.failed = ""
        """Why the bag ended early (a write failed: a full disk), else ''."""
        self._emit(MCAP0_MAGIC)
        self._emit_record(Header(profile=PROFILE,
                                 library=f"mpr_ros msg_bridge.bag (mcap-python {MCAP_VERSION})"))
        self._file.flush()
        meta.write_metadata(self.path, self._metadata(), sync=False)

    # --- low level --------------------------------------------------------------------------

    def _emit(self, data: bytes) -> None:
        view = memoryview(data)
        while view:  # a raw write may take only part (a disk filling up); the next one raises then
            view = view[self._file.write(view):]
        self._offset += len(data)

    @contextlib.contextmanager
    def _guard(self, what: str):
        """Records written inside go to the file whole or not at all: an OSError (a full disk) cuts the
        file back to where they began and ends the bag there (_fail)."""
        good = self._offset
        try:
            yield
        except OSError as err:
            self._fail(err, good, what)

    def _fail(self, err: OSError, good: int, what: str) -> None:
        """The file cut back to ``good`` (its last whole record) and closed with a summary, giving up whole
        chunks from its end until the summary fits (indexed readers need one); a BagError naming the bag,
        the space left and what it keeps."""
        lost = sum(len(v) for v in self._index.values())
        self._chunk, self._index = bytearray(), defaultdict(list)
        free = shutil.disk_usage(self.path).free
        given_up = 0
        while True:
            os.ftruncate(self._file.fileno(), good)
            self._file.seek(good)  # the file position stays where the failed write left it
            self._offset = good
            try:
                self._emit(summary_tail(good, self._metadata(), list(self._schemas.values()),
                                        list(self._channels.values()), dict(self._flushed),
                                        self._chunk_indexes))
                ending = "closed with its summary"
                break
            except OSError:
                if not self._chunk_indexes:
                    os.ftruncate(self._file.fileno(), good)
                    ending = "without a summary (the reader recovers it; `mpr_bag reindex` indexes it)"
                    break
                good = self._chunk_indexes.pop().chunk_start_offset
                for cid, n in self._chunk_counts.pop().items():
                    self._flushed[cid] -= n
                    self.stats.messages -= n
                self.stats.chunks -= 1
                given_up += 1
                self._start = min((c.message_start_time for c in self._chunk_indexes), default=2 ** 63)
                self._end = max((c.message_end_time for c in self._chunk_indexes), default=0)
        if given_up:
            ending += f" (its last {given_up} chunks given up to make room for it)"
        self._file.close()
        self.closed = True
        try:
            meta.write_metadata(self.path, self._metadata(), sync=False)
        except OSError:
            pass  # the metadata.yaml of the previous flush stays
        self.failed = (f"bag {self.path}: writing {what} to {self.file.name} failed ({err.strerror or err}; "
                       f"{free} bytes left on its filesystem): the bag ends at its last whole chunk, "
                       f"{self.stats.chunks} chunks with {self.stats.messages} messages, {ending}; "
                       f"{lost} messages of the open chunk are lost")
        raise BagError(self.failed) from err

    def _emit_record(self, record) -> int:
        builder = RecordBuilder()
        record.write(builder)
        data = builder.end()
        self._emit(data)
        return len(data)

    # --- topics -----------------------------------------------------------------------------

    def add_topic(self, topic: str, type_name: str, offered_qos: Sequence = (), definition: str | None = None,
                  topic_type_hash: str | None = None) -> int:
        """Register a topic (absolute name) and its type; returns the channel id for ``write``.

        offered_qos: the publishers' QoS profiles (rclpy QoSProfile or rosbag2 dicts), as rosbag2 records
        them. definition / topic_type_hash default to the installed .msg files and type description.
        """
        self._check_open()
        if not isinstance(topic, str) or not topic.startswith("/"):
            raise BagError(f"bag topics are absolute ROS names, got {topic!r}")
        type_name = full_type(type_name)
        if any(t.name == topic for t in self._topics.values()):
            raise BagError(f"topic {topic} was added before")
        with self._guard(f"topic {topic}"):
            return self._add_channel(topic, type_name, offered_qos, definition, topic_type_hash)

    def _add_channel(self, topic: str, type_name: str, offered_qos: Sequence, definition: str | None,
                     topic_type_hash: str | None) -> int:
        schema = self._schemas.get(type_name)
        if schema is None:
            text = definition if definition is not None else message_definition(type_name)
            schema = Schema(id=len(self._schemas) + 1, name=type_name, encoding=SCHEMA_ENCODING,
                            data=text.encode("utf-8"))
            self._schemas[type_name] = schema
            self._emit_record(schema)
        digest = topic_type_hash if topic_type_hash is not None else type_hash(type_name)
        qos = list(offered_qos)
        channel = Channel(id=len(self._channels) + 1, topic=topic, message_encoding=MESSAGE_ENCODING,
                          schema_id=schema.id,
                          metadata={"offered_qos_profiles": meta.qos_yaml(qos), "topic_type_hash": digest})
        self._channels[channel.id] = channel
        self._topics[channel.id] = meta.TopicRecord(topic, type_name, [meta.qos_dict(q) if not isinstance(
            q, dict) else q for q in qos], digest)
        self._counts[channel.id] = self._flushed[channel.id] = 0
        self._emit_record(channel)
        self._file.flush()
        return channel.id

    @property
    def topics(self) -> list[meta.TopicRecord]:
        """The topics so far, with their message counts."""
        return self._topic_records(self._counts)

    def _topic_records(self, counts: dict[int, int]) -> list[meta.TopicRecord]:
        for cid, t in self._topics.items():
            t.message_count = counts[cid]
        return list(self._topics.values())

    # --- messages ---------------------------------------------------------------------------

    def write(self, channel_id: int, data, log_time: int, publish_time: int | None = None) -> None:
        """Append one serialized (CDR) message as received: the bytes are written as they are."""
        try:
            n = self._counts[channel_id] = self._counts[channel_id] + 1
        except KeyError:
            raise BagError(f"unknown channel id {channel_id!r} (add_topic returns it)") from None
        chunk = self._chunk
        if not chunk:
            self._chunk_start = self._chunk_end = log_time
            self._chunk_opened = time.monotonic()
        elif log_time < self._chunk_start:
            self._chunk_start = log_time
        elif log_time > self._chunk_end:
            self._chunk_end = log_time
        self._index[channel_id].append((log_time, len(chunk)))
        chunk += _MESSAGE.pack(Opcode.MESSAGE, _MESSAGE_FIXED + len(data), channel_id, n & 0xFFFFFFFF,
                               log_time, log_time if publish_time is None else publish_time)
        chunk += data
        if len(chunk) >= self.chunk_size or time.monotonic() - self._chunk_opened >= self.flush_interval:
            self.flush()

    def write_message(self, channel_id: int, msg, log_time: int | None = None,
                      publish_time: int | None = None) -> None:
        """Serialize an rclpy message (rclpy.serialization) and write it; log_time defaults to now."""
        now = time.time_ns() if log_time is None else log_time
        self.write(channel_id, _serializer()(msg), now, publish_time)

    def maybe_flush(self) -> None:
        """Flush the open chunk if it is older than flush_interval (call from a timer)."""
        if self._chunk and time.monotonic() - self._chunk_opened >= self.flush_interval:
            self.flush()

    def flush(self) -> None:
        """Close the open chunk, write it with its message indexes and hand the file to the OS."""
        self._check_open()
        if not self._chunk:
            return
        with self._guard(f"chunk {self.stats.chunks + 1}"):
            self._write_chunk()
        try:
            meta.write_metadata(self.path, self._metadata(), sync=False)
        except OSError as err:
            self._fail(err, self._offset, "metadata.yaml")
        if self.on_flush is not None:
            self.on_flush(self.stats)

    def _write_chunk(self) -> None:
        data = bytes(self._chunk)
        messages = sum(len(v) for v in self._index.values())
        compressed = self._compress(data)
        chunk_start = self._offset
        chunk_length = self._emit_record(Chunk(
            compression=self.compression, data=compressed, message_start_time=self._chunk_start,
            message_end_time=self._chunk_end, uncompressed_crc=zlib.crc32(data),
            uncompressed_size=len(data)))
        offsets = {}
        for cid, records in self._index.items():
            offsets[cid] = self._offset
            self._emit(message_index(cid, records))
        for cid, records in self._index.items():  # counted once the whole chunk is in the file
            self._flushed[cid] += len(records)
        self._chunk_counts.append({cid: len(records) for cid, records in self._index.items()})
        self._chunk_indexes.append(ChunkIndex(
            message_start_time=self._chunk_start, message_end_time=self._chunk_end,
            chunk_start_offset=chunk_start, chunk_length=chunk_length, message_index_offsets=offsets,
            message_index_length=self._offset - chunk_start - chunk_length, compression=self.compression,
            compressed_size=len(compressed), uncompressed_size=len(data)))
        self._start = min(self._start, self._chunk_start)
        self._end = max(self._end, self._chunk_end)
        self._chunk = bytearray()
        self._index = defaultdict(list)
        self._file.flush()
        self.stats.chunks += 1
        self.stats.messages += messages
        self.stats.bytes = self._offset

    # --- closing ----------------------------------------------------------------------------

    def _check_open(self) -> None:
        if self.closed:
            raise BagError(f"bag {self.path} is closed")

    def _metadata(self) -> dict:
        """metadata.yaml of what the files hold: the earlier files' entries as they were, and this file's
        flushed chunks (every message, once closed)."""
        count = sum(self._flushed.values())
        start = self._start if count else 0
        end = self._end if count else 0
        files = self._earlier_files + [{"path": self.file.name, "start_ns": start, "end_ns": end,
                                        "message_count": count}]
        topics = {t.name: meta.TopicRecord(t.name, t.type, t.offered_qos_profiles, t.type_description_hash,
                                           t.message_count, t.serialization_format)
                  for t in self._earlier_topics}
        for t in self._topic_records(self._flushed):
            earlier = topics.get(t.name)
            topics[t.name] = t if earlier is None else meta.TopicRecord(
                t.name, t.type, t.offered_qos_profiles, t.type_description_hash,
                earlier.message_count + t.message_count, t.serialization_format)
        spans = [(f["start_ns"], f["end_ns"]) for f in files if f["message_count"]]
        first = min((a for a, _ in spans), default=0)
        last = max((b for _, b in spans), default=0)
        return meta.metadata_dict(files, list(topics.values()), first, last, self.custom_data)

    def close(self) -> Path:
        """Flush, write the summary and footer, then metadata.yaml. Returns the bag directory."""
        if self.closed:
            return self.path
        self.flush()
        info = self._metadata()
        with self._guard("the summary"):
            self._emit(summary_tail(self._offset, info, list(self._schemas.values()),
                                    list(self._channels.values()), dict(self._counts), self._chunk_indexes))
            os.fsync(self._file.fileno())
        self._file.close()
        self.closed = True
        meta.write_metadata(self.path, info)
        return self.path

    def __enter__(self) -> "BagWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _earlier(path: Path) -> tuple[list[dict], list[meta.TopicRecord]]:
    """The files and topics (with their counts) that a bag's metadata.yaml lists, to go on after them."""
    if not path.is_dir():
        raise BagError(f"{path} is not a bag directory to add a file to")
    info = meta.read_metadata(path)
    files = [{"path": f["path"], "start_ns": f["starting_time"]["nanoseconds_since_epoch"],
              "end_ns": f["starting_time"]["nanoseconds_since_epoch"] + f["duration"]["nanoseconds"],
              "message_count": f["message_count"]} for f in info.get("files") or []]
    if len(files) != len(info["relative_file_paths"]):
        raise BagError(f"{path / meta.METADATA_FILE}: files and relative_file_paths disagree")
    topics = [meta.TopicRecord(t["topic_metadata"]["name"], t["topic_metadata"]["type"],
                               t["topic_metadata"].get("offered_qos_profiles") or [],
                               t["topic_metadata"].get("type_description_hash", ""), t["message_count"],
                               t["topic_metadata"].get("serialization_format", "cdr"))
              for t in info.get("topics_with_message_count") or []]
    return files, topics


def summary_tail(offset: int, info: dict, schemas: list[Schema], channels: list[Channel],
                 counts: dict[int, int], chunk_indexes: list[ChunkIndex], metadata_count: int = 0,
                 metadata_indexes: Sequence[MetadataIndex] = ()) -> bytes:
    """What closes an MCAP file whose data section ends at ``offset``: the ``rosbag2`` metadata record (of
    ``info``, a metadata.yaml dict), the data end, the summary (schemas, channels, statistics, chunk and
    metadata indexes, summary offsets), the footer and the magic. ``metadata_count`` and
    ``metadata_indexes``: metadata records the data section holds already."""
    out = RecordBuilder()
    Metadata(name="rosbag2", metadata={"serialized_metadata": meta.dump(info[meta.TOP_KEY])}).write(out)
    indexes = [*metadata_indexes, MetadataIndex(offset=offset, length=out.count, name="rosbag2")]
    DataEnd(data_section_crc=0).write(out)
    summary_start = offset + out.count
    builder = RecordBuilder()
    groups = []

    def group(opcode, records):
        start = builder.count
        for r in records:
            r.write(builder)
        if records:
            groups.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + start,
                                        group_length=builder.count - start))

    count = sum(counts.values())
    starts = [c.message_start_time for c in chunk_indexes]
    ends = [c.message_end_time for c in chunk_indexes]
    group(Opcode.SCHEMA, schemas)
    group(Opcode.CHANNEL, channels)
    group(Opcode.STATISTICS, [Statistics(
        message_count=count, schema_count=len(schemas), channel_count=len(channels), attachment_count=0,
        metadata_count=metadata_count + 1, chunk_count=len(chunk_indexes),
        message_start_time=min(starts) if count else 0, message_end_time=max(ends) if count else 0,
        channel_message_counts=dict(counts))])
    group(Opcode.CHUNK_INDEX, chunk_indexes)
    group(Opcode.METADATA_INDEX, indexes)
    summary_offset_start = summary_start + builder.count
    for g in groups:
        g.write(builder)
    summary = builder.end()
    footer_head = struct.pack("<BQQQ", Opcode.FOOTER, 20, summary_start, summary_offset_start)
    footer = RecordBuilder()
    Footer(summary_start=summary_start, summary_offset_start=summary_offset_start,
           summary_crc=zlib.crc32(footer_head, zlib.crc32(summary))).write(footer)
    return out.end() + summary + footer.end() + MCAP0_MAGIC
