"""BagReader: messages of a rosbag2-layout MCAP bag, a bare .mcap file, or a bag whose writer died.

    bag = BagReader("bags/push_sampling")          # a bag directory, a folder of .mcap files, or a .mcap
    bag.topics                                      # {name: TopicInfo(type, message_count, qos, ...)}
    for m in bag.messages(["/mpr/observation"]):    # RawMessage(topic, type, log_time, publish_time, data)
        ...
    for m, msg in bag.decoded():                    # + the rclpy message (rclpy.serialization)
        ...
    bag.recovery                                    # per file: complete, or what was recovered and why

Reading is one pass over each file in file order, record by record (the order they were recorded); it needs
no summary, so a file without one (the writer was killed) is read up to its last whole record: every message
of every chunk that was written whole and passes its CRC. A complete file (summary, footer, magic) is
cross-checked against its statistics. ``topics`` comes from the files' summaries when every file has one
(schemas, channels and statistics: no pass over the messages), otherwise from a full read. The record
framing and the message records inside chunks are parsed here with ``struct`` for speed; every other record
is parsed by the mcap library's record classes, and test_bag.py holds the result to the mcap library's own
reader.

Nothing here imports rclpy except ``decoded()`` (deserialization).
"""
from __future__ import annotations

import re
import struct
import zlib
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path
from typing import Iterable, Iterator, NamedTuple

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, Schema, Statistics
from mcap.writer import MCAP0_MAGIC

from msg_bridge.bag import metadata as meta
from msg_bridge.bag.schema import check_definition, full_type, message_class
from msg_bridge.errors import BagError

_HEAD = struct.Struct("<BQ")
_MESSAGE = struct.Struct("<QHIQQ")  # record length, channel id, sequence, log_time, publish_time
_OPCODE_NAMES = {int(op): op.name.lower() for op in Opcode}
_SPLIT = re.compile(r"_(\d+)\.mcap$")


class RawMessage(NamedTuple):
    """One message as stored: serialized CDR bytes and both time stamps (int ns)."""

    topic: str
    type: str
    log_time: int
    publish_time: int
    data: bytes
    sequence: int = 0


@dataclass
class TopicInfo:
    """A topic of the bag (from the channels of its files, counted while reading)."""

    name: str
    type: str
    message_encoding: str = "cdr"
    schema_encoding: str = "ros2msg"
    definition: str = ""
    offered_qos_profiles: list = field(default_factory=list)
    type_hash: str = ""
    message_count: int = 0
    """Messages of the topic: the files' statistics when ``topics`` came from their summaries, else (and
    after every full ``messages()`` read) those read, which for a damaged file is what was recovered."""


@dataclass
class Recovery:
    """How one file was read."""

    file: Path
    file_size: int = 0
    bytes_read: int = 0
    """Up to the end of the last whole record."""
    messages: int = 0
    chunks: int = 0
    complete: bool = False
    """Summary and footer read: the writer closed the file."""
    problem: str = ""
    """Why reading stopped before the footer ('' when complete)."""

    def describe(self) -> str:
        if self.complete and not self.problem:
            return f"{self.file}: complete, {self.messages} messages in {self.chunks} chunks"
        return (f"{self.file}: {self.problem}; recovered {self.messages} messages in {self.chunks} whole "
                f"chunks ({self.bytes_read} of {self.file_size} bytes)")


def bag_files(path) -> tuple[list[Path], dict | None]:
    """The .mcap files of a bag (a directory with metadata.yaml, a directory of .mcap files, or one file)."""
    path = Path(path)
    if path.is_file():
        return [path], None
    if not path.is_dir():
        raise BagError(f"{path}: no such bag (expected a bag directory or an .mcap file)")
    if (path / meta.METADATA_FILE).is_file():
        info = meta.read_metadata(path)
        files = [path / p for p in info["relative_file_paths"]]
        missing = [str(f) for f in files if not f.is_file()]
        if missing:
            raise BagError(f"{path}: metadata.yaml lists {missing}, which do not exist")
        return files, info

    def split_index(p: Path) -> tuple[int, str]:
        m = _SPLIT.search(p.name)
        return (int(m.group(1)) if m else -1, p.name)

    files = sorted(path.glob("*.mcap"), key=split_index)
    if not files:
        raise BagError(f"{path}: neither metadata.yaml nor any .mcap file in this directory")
    return files, None


def _decompress(chunk: Chunk) -> bytes:
    if chunk.compression == "":
        data = chunk.data
    elif chunk.compression == "zstd":
        import zstandard

        data = zstandard.ZstdDecompressor().decompress(chunk.data, max_output_size=chunk.uncompressed_size)
    elif chunk.compression == "lz4":
        import lz4.frame

        data = lz4.frame.decompress(chunk.data)
    else:
        raise BagError(f"unsupported chunk compression {chunk.compression!r} (expected zstd, lz4 or none)")
    if len(data) != chunk.uncompressed_size:
        raise BagError(f"chunk holds {len(data)} bytes, its header says {chunk.uncompressed_size}")
    if chunk.uncompressed_crc and zlib.crc32(data) != chunk.uncompressed_crc:
        raise BagError("chunk CRC mismatch (the data was changed after it was written)")
    return data


class BagReader:
    """Reads one bag; every error is a BagError naming the file and what was expected."""

    def __init__(self, path):
        self.path = Path(path)
        self.files, self.metadata = bag_files(self.path)
        for f in self.files:
            size = f.stat().st_size
            if size == 0:
                raise BagError(f"{f}: empty file (expected an MCAP file)")
            with open(f, "rb") as fh:
                magic = fh.read(len(MCAP0_MAGIC))
            if magic != MCAP0_MAGIC[:len(magic)] or len(magic) < len(MCAP0_MAGIC):
                raise BagError(f"{f}: not an MCAP file (its first bytes are {magic[:8]!r}, expected the "
                               f"MCAP magic)")
        self._topics: dict[str, TopicInfo] | None = None
        self.recovery: list[Recovery] = []

    # --- records ----------------------------------------------------------------------------

    def _scan(self, file: Path, schemas: dict, channels: dict, rec: Recovery, wanted,
              table: dict[str, TopicInfo]) -> Iterator[RawMessage]:
        """Messages of one file in file order; stops at the first incomplete or corrupt record."""
        rec.file_size = file.stat().st_size
        stats = None
        with open(file, "rb") as f:
            f.read(len(MCAP0_MAGIC))
            offset = len(MCAP0_MAGIC)
            while True:
                head = f.read(9)
                if len(head) < 9:
                    rec.problem = ("the file ends without a summary and footer (its writer did not close "
                                   "it)" if not head else f"truncated record header at byte {offset}")
                    break
                opcode, length = _HEAD.unpack(head)
                name = _OPCODE_NAMES.get(opcode, f"opcode 0x{opcode:02x}")
                if length > rec.file_size - offset - 9:
                    rec.problem = (f"truncated {name} record at byte {offset} ({length} bytes declared, "
                                   f"{rec.file_size - offset - 9} left)")
                    break
                body = f.read(length)
                try:
                    out = self._record(opcode, body, schemas, channels, wanted, table)
                    if opcode == Opcode.STATISTICS:
                        stats = out
                        out = ()
                except Exception as e:  # a damaged record can fail in any parser (struct, zstd, utf-8)
                    rec.problem = f"corrupt {name} record at byte {offset}: {e}"
                    break
                for m in out:
                    rec.messages += 1
                    yield m
                if opcode == Opcode.CHUNK:
                    rec.chunks += 1
                offset += 9 + length
                rec.bytes_read = offset
                if opcode == Opcode.FOOTER:
                    rec.complete = True
                    tail = f.read(len(MCAP0_MAGIC))
                    if tail != MCAP0_MAGIC:
                        rec.problem = "footer not followed by the MCAP magic"
                    break
        if rec.complete and stats is not None and wanted is None and stats.message_count != rec.messages:
            rec.problem = (f"its statistics count {stats.message_count} messages, {rec.messages} were "
                           f"readable")

    def _record(self, opcode: int, body: bytes, schemas: dict, channels: dict, wanted, table) -> Iterable:
        if opcode == Opcode.CHUNK:
            return self._chunk(_decompress(Chunk.read(ReadDataStream(BytesIO(body)))), schemas, channels,
                               wanted, table)
        if opcode == Opcode.MESSAGE:
            return self._chunk(_HEAD.pack(opcode, len(body)) + body, schemas, channels, wanted, table)
        if opcode == Opcode.SCHEMA:
            s = Schema.read(ReadDataStream(BytesIO(body)))
            schemas[s.id] = s
        elif opcode == Opcode.CHANNEL:
            self._channel(Channel.read(ReadDataStream(BytesIO(body))), schemas, channels, table)
        elif opcode == Opcode.STATISTICS:
            return Statistics.read(ReadDataStream(BytesIO(body)))
        return ()

    @staticmethod
    def _channel(c: Channel, schemas: dict, channels: dict, topics: dict[str, TopicInfo]) -> None:
        schema = schemas.get(c.schema_id)
        if schema is None:
            raise BagError(f"channel {c.topic} refers to schema {c.schema_id}, which comes nowhere before it")
        channels[c.id] = (c.topic, schema.name)
        if c.topic not in topics:
            topics[c.topic] = TopicInfo(
                c.topic, schema.name, c.message_encoding, schema.encoding,
                schema.data.decode("utf-8", errors="replace"),
                meta.parse_qos_yaml(c.metadata.get("offered_qos_profiles", "")),
                c.metadata.get("topic_type_hash", ""))
        elif topics[c.topic].type != schema.name:
            raise BagError(f"topic {c.topic} appears with two types, {topics[c.topic].type} and "
                           f"{schema.name}")

    def _chunk(self, data: bytes, schemas: dict, channels: dict, wanted, table) -> list[RawMessage]:
        out = []
        pos, end = 0, len(data)
        counts: dict[int, int] = {}
        unpack_message = _MESSAGE.unpack_from
        while pos < end:
            opcode = data[pos]
            if opcode == Opcode.MESSAGE:
                length, cid, seq, log_time, publish_time = unpack_message(data, pos + 1)
                pos += 9
                if pos + length > end or length < 22:
                    raise BagError(f"a message record inside a chunk runs past its end ({length} bytes at "
                                   f"{pos})")
                try:
                    topic, type_name = channels[cid]
                except KeyError:
                    raise BagError(f"message on channel {cid}, which was never defined") from None
                counts[cid] = counts.get(cid, 0) + 1
                if wanted is None or topic in wanted:
                    out.append(RawMessage(topic, type_name, log_time, publish_time,
                                          data[pos + 22:pos + length], seq))
                pos += length
                continue
            opcode, length = _HEAD.unpack_from(data, pos)
            pos += 9
            if pos + length > end:
                raise BagError(f"a record inside a chunk runs past the chunk's end ({length} bytes at {pos})")
            if opcode == Opcode.SCHEMA:
                s = Schema.read(ReadDataStream(BytesIO(data[pos:pos + length])))
                schemas[s.id] = s
            elif opcode == Opcode.CHANNEL:
                self._channel(Channel.read(ReadDataStream(BytesIO(data[pos:pos + length]))), schemas,
                              channels, table)
            pos += length
        for cid, n in counts.items():
            table[channels[cid][0]].message_count += n
        return out

    def _summary_topics(self) -> dict[str, TopicInfo] | None:
        """The topics from every file's summary section, or None when a file has no readable summary with
        statistics (then only a full read can say what the file holds)."""
        table: dict[str, TopicInfo] = {}
        for file in self.files:
            try:
                with open(file, "rb") as f:
                    summary = make_reader(f).get_summary()
            except Exception:  # no footer (writer killed) or a damaged summary: read the file instead
                return None
            if summary is None or summary.statistics is None:
                return None
            channels: dict[int, tuple[str, str]] = {}
            for c in summary.channels.values():
                self._channel(c, summary.schemas, channels, table)
            for cid, n in summary.statistics.channel_message_counts.items():
                if cid not in channels:
                    return None
                table[channels[cid][0]].message_count += n
        return table

    # --- public -----------------------------------------------------------------------------

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[RawMessage]:
        """Every readable message of the bag, file by file in file order; ``recovery`` fills as it goes."""
        wanted = None if topics is None else set(topics)
        table: dict[str, TopicInfo] = {}
        self.recovery = []
        for file in self.files:
            rec = Recovery(file)
            self.recovery.append(rec)
            yield from self._scan(file, {}, {}, rec, wanted, table)
        if wanted is None:  # a full read: its counts are what could be read
            self._topics = table
        if self.metadata is not None and wanted is None:
            listed = self.metadata.get("message_count")
            got = sum(r.messages for r in self.recovery)
            if isinstance(listed, int) and listed != got and all(r.complete for r in self.recovery):
                self.recovery[-1].problem = (self.recovery[-1].problem or
                                             f"metadata.yaml lists {listed} messages, the files hold {got}")

    @property
    def topics(self) -> dict[str, TopicInfo]:
        """Topics of the bag with their message counts: from the files' summaries, or a full read of the bag
        when a file has none (``recovery`` then says how each file was read)."""
        if self._topics is None:
            self._topics = self._summary_topics()
        if self._topics is None:
            for _ in self.messages():
                pass
        return self._topics

    @property
    def complete(self) -> bool:
        """Every file read whole up to its footer, with no problem (reads the bag if it was not read yet)."""
        if not self.recovery:
            for _ in self.messages():
                pass
        return all(r.complete and not r.problem for r in self.recovery)

    def decoded(self, topics: Iterable[str] | None = None) -> Iterator[tuple[RawMessage, object]]:
        """(RawMessage, rclpy message) pairs; each topic's schema is first checked against the installed type.

        BagError when a topic's encoding is not cdr, its schema's fields differ from the installed .msg
        definition, or a message does not deserialize as its type.
        """
        from rclpy.serialization import deserialize_message

        classes: dict[str, object] = {}
        for m in self.messages(topics):
            cls = classes.get(m.topic)
            if cls is None:
                cls = classes[m.topic] = self.message_class(m.topic)
            try:
                msg = deserialize_message(m.data, cls)
            except Exception as e:  # rclpy raises a bare RuntimeError/ RCLError on bad CDR
                raise BagError(f"{self.path}: a message on {m.topic} (log_time {m.log_time}) does not "
                               f"deserialize as {m.type}: {e}") from None
            yield m, msg

    def message_class(self, topic: str):
        """The installed rclpy class of a topic, once its encoding and schema are checked (else BagError)."""
        info = self.topics.get(topic)
        if info is None:
            raise BagError(f"{self.path}: no topic {topic}")
        if info.message_encoding != "cdr":
            raise BagError(f"{self.path}: topic {topic} has message encoding {info.message_encoding!r}, "
                           f"expected 'cdr'")
        try:
            full_type(info.type)
            if info.schema_encoding == "ros2msg":
                check_definition(info.definition, info.type)
            return message_class(info.type)
        except BagError as e:
            raise BagError(f"{self.path}: topic {topic}: {e}") from None

    def describe(self) -> str:
        return "; ".join(r.describe() for r in self.recovery)
