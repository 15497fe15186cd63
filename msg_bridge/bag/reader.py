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
of every chunk that was written whole and passes its CRC. A damaged record costs only itself: reading goes
on at the next chunk (FileScan says how it finds it), and ``recovery`` lists each damaged byte range with
the messages lost there. A complete file (summary, footer, magic) is cross-checked against its statistics.
``topics`` comes from the files' summaries when every file has one (schemas, channels and statistics: no
pass over the messages), otherwise from a full read. The record framing and the message records inside
chunks are parsed here with ``struct`` for speed; every other record is parsed by the mcap library's record
classes, and test_bag.py holds the result to the mcap library's own reader.

Nothing here imports rclpy except ``decoded()`` (deserialization).
"""
from __future__ import annotations

import mmap
import re
import struct
import zlib
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path
from typing import Iterable, Iterator, NamedTuple, Sequence

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import (Attachment, Channel, Chunk, ChunkIndex, DataEnd, Footer, MessageIndex, Metadata,
                          MetadataIndex, Schema, Statistics, SummaryOffset)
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
class Damage:
    """A byte range of a file that could not be read, and what it cost."""

    start: int
    end: int
    cause: str
    lost: int | None = None
    """Messages of the chunks in the range, when the file's chunk index says (None: unknown)."""

    def describe(self) -> str:
        lost = "unknown" if self.lost is None else self.lost
        return f"bytes {self.start}-{self.end} damaged ({self.cause}): {lost} messages lost"


@dataclass
class Recovery:
    """How one file was read."""

    file: Path
    file_size: int = 0
    bytes_read: int = 0
    """Up to the end of the last whole record read."""
    messages: int = 0
    chunks: int = 0
    complete: bool = False
    """Footer read: the writer closed the file."""
    damage: list[Damage] = field(default_factory=list)
    """Every damaged range, in file order; reading went on after each at the next readable chunk."""
    notes: list[str] = field(default_factory=list)
    """What else keeps the file from being whole (no footer, a summary failing its CRC, counts differing)."""

    @property
    def problem(self) -> str:
        """Everything that was wrong with the file ('' when it was read whole)."""
        return "; ".join([d.describe() for d in self.damage] + self.notes)

    def describe(self) -> str:
        if self.complete and not self.problem:
            return f"{self.file}: complete, {self.messages} messages in {self.chunks} chunks"
        return (f"{self.file}: {self.problem}; recovered {self.messages} messages in {self.chunks} whole "
                f"chunks (read to byte {self.bytes_read} of {self.file_size})")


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


def parse_record(cls, body):
    """One record of the mcap library's classes from its body (the bytes after opcode and length)."""
    return cls.read(ReadDataStream(BytesIO(body)))


def _add_channel(c: Channel, schemas: dict, channels: dict, topics: dict[str, TopicInfo]) -> None:
    schema = schemas.get(c.schema_id)
    if schema is None:
        raise BagError(f"channel {c.topic} refers to schema {c.schema_id}, which comes nowhere before it")
    channels[c.id] = (c.topic, schema.name, c)
    if c.topic not in topics:
        topics[c.topic] = TopicInfo(
            c.topic, schema.name, c.message_encoding, schema.encoding,
            schema.data.decode("utf-8", errors="replace"),
            meta.parse_qos_yaml(c.metadata.get("offered_qos_profiles", "")),
            c.metadata.get("topic_type_hash", ""))
    elif topics[c.topic].type != schema.name:
        raise BagError(f"topic {c.topic} appears with two types, {topics[c.topic].type} and {schema.name}")


def _chunk_messages(data: bytes, schemas: dict, channels: dict, wanted, table) -> list[RawMessage]:
    """The messages of a chunk's records (all or none: a bad record fails the chunk)."""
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
                raise BagError(f"a message record inside a chunk runs past its end ({length} bytes at {pos})")
            try:
                topic, type_name, _ = channels[cid]
            except KeyError:
                raise BagError(f"message on channel {cid}, which was never defined") from None
            counts[cid] = counts.get(cid, 0) + 1
            if wanted is None or topic in wanted:
                out.append(RawMessage(topic, type_name, log_time, publish_time, data[pos + 22:pos + length],
                                      seq))
            pos += length
            continue
        opcode, length = _HEAD.unpack_from(data, pos)
        pos += 9
        if pos + length > end:
            raise BagError(f"a record inside a chunk runs past the chunk's end ({length} bytes at {pos})")
        if opcode == Opcode.SCHEMA:
            s = parse_record(Schema, data[pos:pos + length])
            schemas[s.id] = s
        elif opcode == Opcode.CHANNEL:
            _add_channel(parse_record(Channel, data[pos:pos + length]), schemas, channels, table)
        pos += length
    for cid, n in counts.items():
        table[channels[cid][0]].message_count += n
    return out


_CHECKED = {Opcode.METADATA: Metadata, Opcode.ATTACHMENT: Attachment, Opcode.DATA_END: DataEnd,
            Opcode.FOOTER: Footer, Opcode.CHUNK_INDEX: ChunkIndex, Opcode.METADATA_INDEX: MetadataIndex,
            Opcode.SUMMARY_OFFSET: SummaryOffset}
"""Records parsed only to tell a whole one from damage (their content is not used here)."""
_CHAIN = {Opcode.MESSAGE_INDEX: MessageIndex, Opcode.SCHEMA: Schema, Opcode.CHANNEL: Channel,
          Opcode.METADATA: Metadata, Opcode.ATTACHMENT: Attachment}
"""Records that may lie between a chunk and the next one: a resync parses those it lands on."""
_CHUNK_MIN = 40  # a chunk's fixed fields: start, end, uncompressed size, CRC, compression, records length
_FOOTER = struct.Struct("<BQQQI")  # opcode, length, summary start, summary offset start, summary CRC


class Record(NamedTuple):
    """A record of a file that reads whole: its extent, opcode and body; a chunk's decompressed records and
    messages, or a bare message's."""

    offset: int
    end: int
    opcode: int
    body: bytes
    data: bytes = b""
    messages: Sequence[RawMessage] = ()


class _Copy(str):
    """Why a record is skipped that is whole but a copy of one read before (a duplicated block)."""


class FileScan:
    """The records of one file in file order, past its damage: ``records()`` yields what reads whole and fills
    ``rec`` (a Recovery) with every damaged range.

    A damaged record costs its own bytes only. When the summary is intact (footer and magic in place, the
    summary's CRC checks), its chunk index says where every chunk lies and how many messages each holds, so
    a damaged chunk costs its own messages and the next one is read at its indexed offset. Otherwise (a
    killed writer, a shifted or damaged summary) reading goes on at the damaged record's declared end when
    the records from there parse up to a chunk whose CRC checks, else at the next chunk record found by
    scanning forward whose CRC checks; a chunk read before (a duplicated block) is skipped.
    """

    def __init__(self, mm, rec: Recovery, wanted=None, table: dict[str, TopicInfo] | None = None):
        self.mm, self.rec, self.wanted = mm, rec, wanted
        self.table = {} if table is None else table
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, tuple[str, str, Channel]] = {}
        self.statistics: Statistics | None = None
        self.index: list[ChunkIndex] = []
        self.data_end = len(mm)
        rec.file_size = len(mm)
        self._seen: dict[tuple, int] = {}
        self._past_data = False
        self._summary()

    # --- the summary ------------------------------------------------------------------------

    def _summary(self) -> None:
        """Use the summary section when its CRC checks: schemas, channels, statistics and chunk index."""
        mm, size = self.mm, len(self.mm)
        foot = size - len(MCAP0_MAGIC) - _FOOTER.size
        if foot < len(MCAP0_MAGIC) or mm[foot + _FOOTER.size:] != MCAP0_MAGIC:
            return
        opcode, length, start, _, crc = _FOOTER.unpack_from(mm, foot)
        if opcode != Opcode.FOOTER or length != 20 or not len(MCAP0_MAGIC) <= start <= foot:
            return
        if crc and zlib.crc32(mm[start:foot + _FOOTER.size - 4]) != crc:
            self.rec.notes.append(f"the summary section (from byte {start}) fails its CRC, so the file was "
                                  f"read without it")
            return
        schemas, channels, index, stats = {}, {}, [], None
        pos = start
        try:
            while pos < foot:
                opcode, length = _HEAD.unpack_from(mm, pos)
                body = mm[pos + 9:pos + 9 + length]
                if opcode == Opcode.SCHEMA:
                    s = parse_record(Schema, body)
                    schemas[s.id] = s
                elif opcode == Opcode.CHANNEL:
                    _add_channel(parse_record(Channel, body), schemas, channels, self.table)
                elif opcode == Opcode.CHUNK_INDEX:
                    index.append(parse_record(ChunkIndex, body))
                elif opcode == Opcode.STATISTICS:
                    stats = parse_record(Statistics, body)
                pos += 9 + length
        except Exception as e:  # a summary whose CRC is 0 (not computed) can still be damaged
            self.rec.notes.append(f"the summary section (from byte {start}) does not parse ({e}), so the "
                                  f"file was read without it")
            return
        if not index or (stats is not None and stats.chunk_count != len(index)):
            return  # no complete chunk index: the records themselves say where the chunks are
        self.schemas, self.channels, self.statistics = schemas, channels, stats
        self.index = sorted(index, key=lambda c: c.chunk_start_offset)
        self.data_end = start

    def _indexed_count(self, ci: ChunkIndex) -> int | None:
        """Messages of an indexed chunk, from its message index records (None when one does not read)."""
        n = 0
        for offset in ci.message_index_offsets.values():
            if offset + 15 > len(self.mm):
                return None
            opcode, length = _HEAD.unpack_from(self.mm, offset)
            (size,) = struct.unpack_from("<I", self.mm, offset + 11)
            if opcode != Opcode.MESSAGE_INDEX or length != 6 + size or size % 16:
                return None
            n += size // 16
        return n

    # --- records ----------------------------------------------------------------------------

    def records(self) -> Iterator[Record]:
        """Every record that reads whole, in file order."""
        if not self.index:
            yield from self._sequential(len(MCAP0_MAGIC), self.data_end, resync=True)
            return
        pos = len(MCAP0_MAGIC)
        for ci in self.index:
            start, end = ci.chunk_start_offset, ci.chunk_start_offset + ci.chunk_length
            if start < pos or end > self.data_end:
                continue  # an index entry that overlaps another or runs past the data
            yield from self._sequential(pos, start, resync=False)
            if end - start >= 9 and _HEAD.unpack_from(self.mm, start) == (Opcode.CHUNK, end - start - 9):
                got = self._record(start, end)
            else:
                got = f"no chunk record at byte {start}, where the chunk index has one"
            if isinstance(got, Record):
                yield got
            else:
                self._damage(start, end, got, self._indexed_count(ci))
            pos = end
        yield from self._sequential(pos, self.data_end, resync=False)
        self.rec.complete = True  # the footer's CRC checked

    def _damage(self, start: int, end: int, cause: str, lost: int | None) -> None:
        self.rec.damage.append(Damage(start, end, cause, lost))

    def _sequential(self, pos: int, end: int, resync: bool) -> Iterator[Record]:
        """Records from pos to end, each parsed; past a bad one at the resync point (a whole file without its
        summary) or at ``end`` (a stretch between indexed chunks, which holds no message)."""
        mm = self.mm
        while pos < end:
            lost = None if resync and not self._past_data else 0  # no message follows the data end
            if end - pos < 9:
                self._damage(pos, end, f"truncated record header at byte {pos}", lost)
                return
            opcode, length = _HEAD.unpack_from(mm, pos)
            name = _OPCODE_NAMES.get(opcode, f"opcode 0x{opcode:02x}")
            if length > end - pos - 9:
                got = f"truncated {name} record at byte {pos} ({length} bytes declared, {end - pos - 9} left)"
                declared = None
            else:
                declared = pos + 9 + length
                got = self._record(pos, declared)
            if isinstance(got, _Copy):
                self._damage(pos, declared, got, 0)
                pos = declared
                continue
            if isinstance(got, Record):
                yield got
                pos = declared
                self._past_data |= opcode == Opcode.DATA_END
                if opcode == Opcode.FOOTER:
                    self.rec.complete = True
                    if mm[pos:pos + len(MCAP0_MAGIC)] != MCAP0_MAGIC:
                        self.rec.notes.append("footer not followed by the MCAP magic")
                    return
                continue
            nxt = self._resync(pos, declared, end) if resync else end
            self._damage(pos, nxt, got, lost)
            pos = nxt
        if resync and not self.rec.complete and (not self.rec.damage or self.rec.damage[-1].end < end):
            self.rec.notes.append("the file ends without a summary and footer (its writer did not close it)")

    def _record(self, pos: int, end: int) -> Record | str:
        """The record at pos, parsed (a chunk decompressed and CRC checked, its messages read), or why not."""
        opcode = self.mm[pos]
        name = _OPCODE_NAMES.get(opcode, f"opcode 0x{opcode:02x}")
        if opcode == 0 or 0x10 <= opcode < 0x80:
            return f"no record at byte {pos} ({name} is no MCAP opcode)"
        body = self.mm[pos + 9:end]
        try:
            if opcode == Opcode.CHUNK:
                chunk = parse_record(Chunk, body)
                data = _decompress(chunk)
                key = (chunk.uncompressed_crc, chunk.uncompressed_size, chunk.message_start_time,
                       chunk.message_end_time, len(body))
                first = self._seen.setdefault(key, pos)
                if first != pos:
                    return _Copy(f"a second copy of the chunk at byte {first}, skipped")
            elif opcode == Opcode.MESSAGE:
                data = bytes(self.mm[pos:end])
            else:
                data = b""
                self._check(opcode, body)
        except Exception as e:  # a damaged record can fail in any parser (struct, zstd, utf-8)
            return f"corrupt {name} record at byte {pos}: {e}"
        messages = ()
        if opcode in (Opcode.CHUNK, Opcode.MESSAGE):
            try:
                messages = _chunk_messages(data, self.schemas, self.channels, self.wanted, self.table)
            except BagError as e:  # whole and CRC-clean, but its records do not read: it costs itself only
                return f"{name} record at byte {pos}: {e}"
            self.rec.messages += len(messages)
            self.rec.chunks += opcode == Opcode.CHUNK
        self.rec.bytes_read = end
        return Record(pos, end, opcode, body, data, messages)

    def _check(self, opcode: int, body: bytes) -> None:
        """Parse a record that is not a chunk or message: schemas, channels and statistics are kept."""
        if opcode == Opcode.SCHEMA:
            s = parse_record(Schema, body)
            self.schemas[s.id] = s
        elif opcode == Opcode.CHANNEL:
            _add_channel(parse_record(Channel, body), self.schemas, self.channels, self.table)
        elif opcode == Opcode.STATISTICS:
            self.statistics = parse_record(Statistics, body)
        elif opcode == Opcode.MESSAGE_INDEX:  # its lengths only: parsing every entry slows every read
            (size,) = struct.unpack_from("<I", body, 2)
            if len(body) != 6 + size or size % 16:
                raise BagError(f"message index of {len(body)} bytes lists {size} bytes of entries")
        elif opcode in _CHECKED:
            parse_record(_CHECKED[opcode], body)

    def _resync(self, pos: int, declared: int | None, end: int) -> int:
        """Where reading goes on after the bad record at pos."""
        if declared is not None and self._chain_reads(declared, end):
            return declared  # only the record's content was damaged: what follows it reads
        return self._next_chunk(pos + 1, end)

    def _chain_reads(self, pos: int, end: int) -> bool:
        """The records from pos parse, up to a chunk whose CRC checks, the data end or the file's end."""
        mm = self.mm
        for _ in range(256):
            if pos == end:
                return True
            if end - pos < 9:
                return False
            opcode, length = _HEAD.unpack_from(mm, pos)
            if length > end - pos - 9:
                return False
            body = mm[pos + 9:pos + 9 + length]
            try:
                if opcode == Opcode.CHUNK:
                    chunk = parse_record(Chunk, body)
                    _decompress(chunk)
                    return bool(chunk.uncompressed_crc)
                if opcode in (Opcode.DATA_END, Opcode.FOOTER):
                    return True
                parse_record(_CHAIN[opcode], body)
            except Exception:  # not a record there, or a damaged one: pos is no place to go on from
                return False
            pos += 9 + length
        return False

    def _next_chunk(self, pos: int, end: int) -> int:
        """The offset of the first chunk record at or after pos whose CRC checks (end when there is none)."""
        mm = self.mm
        while True:
            i = mm.find(b"\x06", pos, end)
            if i < 0 or end - i < 9 + _CHUNK_MIN:
                return end
            (length,) = struct.unpack_from("<Q", mm, i + 1)
            (compression,) = struct.unpack_from("<I", mm, i + 9 + 28)
            if _CHUNK_MIN <= length <= end - i - 9 and compression <= 4:
                try:
                    chunk = parse_record(Chunk, mm[i + 9:i + 9 + length])
                    if chunk.uncompressed_crc:
                        _decompress(chunk)
                        return i
                except Exception:  # a 0x06 byte that starts no chunk
                    pass
            pos = i + 1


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

    def _scan(self, file: Path, rec: Recovery, wanted, table: dict[str, TopicInfo]) -> Iterator[RawMessage]:
        """Messages of one file in file order, past its damaged ranges."""
        with open(file, "rb") as f, mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as mm:
            scan = FileScan(mm, rec, wanted, table)
            for r in scan.records():
                yield from r.messages
        stats = scan.statistics
        if not (rec.complete and stats is not None and wanted is None):
            return
        unknown = [d for d in rec.damage if d.lost is None]
        if len(unknown) == 1 and scan.index:  # the statistics of an intact summary say what the rest lost
            unknown[0].lost = stats.message_count - rec.messages - sum(d.lost for d in rec.damage if d.lost)
        if not rec.damage and stats.message_count != rec.messages:
            rec.notes.append(f"its statistics count {stats.message_count} messages, {rec.messages} were "
                             f"readable")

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
            channels: dict[int, tuple] = {}
            for c in summary.channels.values():
                _add_channel(c, summary.schemas, channels, table)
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
            yield from self._scan(file, rec, wanted, table)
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
