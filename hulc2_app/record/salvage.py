"""Reading an MCAP file record by record past damage: what recovery keeps and verification reports.

mcap's StreamReader stops at the first unreadable byte, which would throw away every intact second
after a flipped bit. Our recordings are a flat sequence of top-level records (header, metadata, one
zstd chunk per second followed by its message indexes), so a damaged stretch can be stepped over:
after a record that does not parse, the next good chunk is found by scanning for a chunk record
whose data decompresses and matches its CRC (a check no random bytes pass).

A file may also have been made to hurt, so no number in it is believed further than it can be checked:

- a chunk is decompressed only up to the size it declares, and only if that is under MAX_CHUNK_BYTES:
  a decompression bomb (a few kB of zstd holding gigabytes) is damage, not memory;
- a chunk is read by its own fields and checked by its CRC, so a wrong record length hides none of
  the chunks after it, and a wrong data length is tried against the record's length;
- every other record must be exactly as long as its length field says (mcap writes no padding);
- the search for the next good chunk rejects almost every candidate from its header alone, and the
  few whose headers hold but whose data does not may cost together SEARCH_BUDGET times the file's
  size before the rest is given up: a file of fake chunk headers is read in time linear in its size.
"""

from __future__ import annotations

import io
import mmap
import re
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

import zstandard
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    McapRecord,
    Message,
    MessageIndex,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)
from mcap.stream_reader import breakup_chunk

MAGIC = b"\x89MCAP0\r\n"
_HEADER = 9  # opcode (1 byte) + record length (8 bytes)
_CHUNK_FIXED = 8 + 8 + 8 + 4  # start time, end time, uncompressed size, CRC: then the compression string
_CHUNK_HEAD_MAX = _HEADER + _CHUNK_FIXED + 4 + len("zstd") + 8  # everything before a chunk's data, at its longest
_COMPRESSIONS = ("", "zstd", "lz4")
# One chunk of ours is one second: about 130 kB of records at 15 Hz with the default cameras (the largest of a
# 28-second recording is 133 kB; tests/test_hostile_recordings.py checks it). 64 MiB leaves room for cameras many times
# larger; a chunk that declares more is damage or a decompression bomb and is never decompressed.
MAX_CHUNK_BYTES = 64 << 20
# Candidate chunks whose headers hold but whose data does not may cost, all together, this many times the file's size
# (plus one largest chunk) to check; then the rest of the file is reported unreadable without being searched. Real
# damage costs a sliver of it (the damaged chunk itself): only a file crafted to be slow runs out.
SEARCH_BUDGET = 2
# Where a chunk record could start, as every written chunk's fields agree: its opcode (0x06); length, start and end
# times; a CRC that is not zero; and a compression this reader knows, with data that starts with that compression's
# magic number or, uncompressed (the first branch), a data length equal to the uncompressed size. Matched in C, so
# the many fake headers a file can hold cost next to nothing; what matches is checked further (_plausible) before
# any of its data is read.
_CANDIDATE = re.compile(rb"\x06(?=.{24}(?:(.{8})(?!\x00{4}).{4}\x00{4}\1"
                        rb"|.{8}(?!\x00{4}).{4}(?:\x04\x00{3}zstd.{8}\x28\xb5\x2f\xfd|\x03\x00{3}lz4.{8}\x04\x22\x4d\x18)))",
                        re.DOTALL)
_FIELDS = struct.Struct("<QQQQII")  # a chunk's length, start and end times, uncompressed size, CRC, name length
_LENGTH = struct.Struct("<Q")
_CUT_OFF = "the file ends inside a record (it was cut off)"
_RECORDS = {Opcode.ATTACHMENT: Attachment, Opcode.ATTACHMENT_INDEX: AttachmentIndex, Opcode.CHANNEL: Channel,
            Opcode.CHUNK_INDEX: ChunkIndex, Opcode.DATA_END: DataEnd, Opcode.FOOTER: Footer, Opcode.HEADER: Header,
            Opcode.MESSAGE_INDEX: MessageIndex, Opcode.METADATA: Metadata, Opcode.METADATA_INDEX: MetadataIndex,
            Opcode.SCHEMA: Schema, Opcode.STATISTICS: Statistics, Opcode.SUMMARY_OFFSET: SummaryOffset}


@dataclass(frozen=True)
class Damage:
    """An unreadable stretch of a file: from byte `start` to the next readable chunk (None: the end).

    start == end marks a record that was damaged but still read whole (a wrong length field)."""

    start: int
    end: int | None
    reason: str


class Unreadable(Exception):
    """Bytes that are not a record this reader can read safely; reason says why, for the user."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


def _reason(exc: Exception) -> str:
    return f"unreadable bytes ({type(exc).__name__}: {exc})" if str(exc) else f"unreadable bytes ({type(exc).__name__})"


def _stored_bound(size: int) -> int:
    """The most bytes compressed data holding `size` bytes can take (zstd and lz4 add under 1 % to data that does
    not compress, such as JPEG)."""
    return size + size // 64 + 1024


@dataclass(frozen=True)
class _ChunkHead:
    """A chunk record's fields before its data, as the file states them (not yet believed)."""

    length: int  # the record's length field
    start_time: int
    end_time: int
    uncompressed_size: int
    crc: int
    compression: str
    data_start: int  # where the data begins, counted from the record's first byte
    data_length: int  # the data's own length field

    def length_for(self, data_length: int) -> int:
        """The record length that goes with a data length."""
        return self.data_start - _HEADER + data_length


def _chunk_head(buffer, pos: int) -> _ChunkHead:
    """The fields of the chunk record at pos; Unreadable if they are cut off or declare more than is ever decoded."""
    fixed = pos + _HEADER + _CHUNK_FIXED
    if fixed + 4 > len(buffer):
        raise Unreadable(_CUT_OFF)
    length, start, end, size, crc, name_length = _FIELDS.unpack_from(buffer, pos + 1)
    name = bytes(buffer[fixed + 4:fixed + 4 + name_length]) if name_length <= len("zstd") else b"?"
    if name.decode("ascii", "replace") not in _COMPRESSIONS:
        raise Unreadable(f"unreadable bytes (the chunk at byte {pos} names no compression this reader knows)")
    data_start = _HEADER + _CHUNK_FIXED + 4 + name_length + 8
    if pos + data_start > len(buffer):
        raise Unreadable(_CUT_OFF)
    if size > MAX_CHUNK_BYTES:
        raise Unreadable(f"a chunk declares {size:,} bytes of records, more than the {MAX_CHUNK_BYTES >> 20} MiB any "
                         "recording holds (damage or a decompression bomb; not decoded)")
    (data_length,) = _LENGTH.unpack_from(buffer, pos + data_start - 8)
    return _ChunkHead(length, start, end, size, crc, name.decode(), data_start, data_length)


def _chunk(head: _ChunkHead, data: bytes) -> Chunk:
    if len(data) > _stored_bound(head.uncompressed_size):
        raise Unreadable("unreadable bytes (a chunk's data is larger than any data holding what it declares)")
    return Chunk(compression=head.compression, data=data, message_start_time=head.start_time,
                 message_end_time=head.end_time, uncompressed_crc=head.crc, uncompressed_size=head.uncompressed_size)


def chunk_data(chunk: Chunk) -> bytes:
    """A chunk's records as bytes: decompressed to no more than it declares (and never past MAX_CHUNK_BYTES), then
    checked against its CRC. Unreadable if any of that fails."""
    declared = chunk.uncompressed_size
    if declared > MAX_CHUNK_BYTES:
        raise Unreadable(f"a chunk declares {declared:,} bytes of records, more than the {MAX_CHUNK_BYTES >> 20} MiB "
                         "any recording holds (damage or a decompression bomb; not decoded)")
    try:
        if chunk.compression == "zstd":
            # the window is capped too: a frame header may ask for a window far larger than the chunk
            decompressor = zstandard.ZstdDecompressor(max_window_size=MAX_CHUNK_BYTES)
            with decompressor.stream_reader(chunk.data, read_across_frames=True) as reader:
                data = reader.read(declared + 1)
        elif chunk.compression == "lz4":
            import lz4.frame  # only other recorders write lz4

            data = lz4.frame.LZ4FrameDecompressor().decompress(chunk.data, max_length=declared + 1)
        elif chunk.compression == "":
            data = chunk.data
        else:
            raise Unreadable(f"unreadable bytes (a chunk compressed with {chunk.compression!r}, unknown to this reader)")
    except (zstandard.ZstdError, RuntimeError) as exc:  # what zstandard and lz4 raise for bytes that are not theirs
        raise Unreadable(_reason(exc)) from exc
    if len(data) > declared:
        raise Unreadable("a chunk's data decompresses to more than it declares (damage or a decompression bomb; "
                         "not decoded)")
    if len(data) < declared:
        raise Unreadable("a chunk's data holds less than it declares (the file was changed on disk)")
    if chunk.uncompressed_crc and zlib.crc32(data) != chunk.uncompressed_crc:
        raise Unreadable("a chunk's checksum does not match its bytes (the file was changed on disk)")
    return data


def chunk_records(chunk: Chunk) -> list[McapRecord]:
    """The records inside a chunk (schemas, channels, messages), its data decompressed and checked as chunk_data does."""
    data = chunk_data(chunk)
    opened = Chunk(compression="", data=data, message_start_time=chunk.message_start_time,
                   message_end_time=chunk.message_end_time, uncompressed_crc=0, uncompressed_size=len(data))
    try:
        return breakup_chunk(opened)
    except Exception as exc:  # noqa: BLE001 - the record decoders raise many kinds; any of them means unreadable
        raise Unreadable(_reason(exc)) from exc


def read_chunk(file: BinaryIO, offset: int, size: int) -> Chunk:
    """The chunk record at offset in an open file of `size` bytes, its fields checked before its data is read
    (a summary's index can point anywhere and declare anything)."""
    file.seek(offset)
    head_bytes = file.read(_CHUNK_HEAD_MAX)
    if not head_bytes or head_bytes[0] != Opcode.CHUNK:
        raise Unreadable(f"unreadable bytes (the summary points at byte {offset}, where no chunk starts)")
    head = _chunk_head(head_bytes, 0)
    if offset + head.data_start + head.data_length > size:
        raise Unreadable(_CUT_OFF)
    if head.data_length > _stored_bound(head.uncompressed_size):  # before reading it: it is the file's to say
        raise Unreadable("unreadable bytes (a chunk's data is larger than any data holding what it declares)")
    file.seek(offset + head.data_start)
    return _chunk(head, file.read(head.data_length))


class _Walk:
    """One walk through a file's data section: where the failed checks' budget stands."""

    def __init__(self, data, open_chunks: bool) -> None:
        self.data = data
        self.size = len(data)
        self.open_chunks = open_chunks
        self.budget = SEARCH_BUDGET * self.size + MAX_CHUNK_BYTES
        self.exhausted = False

    def records(self) -> Iterator[McapRecord | Damage]:
        """What walk() yields: records in order, a Damage where the next good chunk had to be searched for."""
        pos = len(MAGIC)
        while pos < self.size:
            try:
                items, end = self._read(pos)
            except Unreadable as exc:
                found = self._search(pos + 1)
                if found is None:
                    rest = ("; the rest of the file was not searched (too much of it looks like records and is not)"
                            if self.exhausted else "")
                    yield Damage(pos, None, exc.reason + rest)
                    return
                following, items, end = found
                yield Damage(pos, following, exc.reason)
            else:
                if self.data[pos] == Opcode.DATA_END:
                    return
            yield from items
            pos = end

    def _read(self, pos: int) -> tuple[list[McapRecord | Damage], int]:
        """The record at pos (a chunk's inner records, or with open_chunks False the checked chunk itself), and where
        the next record begins."""
        if pos + _HEADER > self.size:
            raise Unreadable(_CUT_OFF)
        opcode = self.data[pos]
        if opcode == Opcode.CHUNK:
            return self._read_chunk(pos)
        if opcode not in _RECORDS and opcode != Opcode.MESSAGE:
            raise Unreadable(f"unreadable bytes (no MCAP record starts at byte {pos})")
        (length,) = _LENGTH.unpack_from(self.data, pos + 1)
        end = pos + _HEADER + length
        if end > self.size:
            raise Unreadable(_CUT_OFF)
        stream = ReadDataStream(io.BytesIO(self.data[pos + _HEADER:end]))
        try:
            record = Message.read(stream, length) if opcode == Opcode.MESSAGE else _RECORDS[opcode].read(stream)
        except Exception as exc:  # noqa: BLE001 - the record decoders raise many kinds; any of them means unreadable
            self.budget -= length
            raise Unreadable(_reason(exc)) from exc
        if stream.count != length:
            self.budget -= length
            raise Unreadable(f"unreadable bytes (the record at byte {pos} is not as long as its length field says)")
        return [record], end

    def _read_chunk(self, pos: int) -> tuple[list[McapRecord | Damage], int]:
        """A chunk read by its data length field or, if that does not hold, by the length its record length implies:
        a bit flipped in either field leaves the chunk readable by the other."""
        head = _chunk_head(self.data, pos)
        implied = head.length - head.length_for(0)
        tries = [head.data_length] + ([implied] if 0 <= implied != head.data_length else [])
        failure = None
        for data_length in tries:
            try:
                items = self._open(head, pos, data_length)
            except Unreadable as exc:
                failure = failure or exc
                continue
            if data_length != head.data_length or head.length != head.length_for(data_length):
                items.insert(0, Damage(pos, pos, "a chunk's length field is wrong (its data checks out and was kept)"))
            return items, pos + head.data_start + data_length
        raise failure

    def _open(self, head: _ChunkHead, pos: int, data_length: int) -> list[McapRecord]:
        start = pos + head.data_start
        if start + data_length > self.size:
            raise Unreadable(_CUT_OFF)
        try:
            chunk = _chunk(head, bytes(self.data[start:start + data_length]))
            if self.open_chunks:
                return chunk_records(chunk)
            chunk_data(chunk)  # decompress and check, parse nothing
            return [chunk]
        except Unreadable:
            self.budget -= data_length + head.uncompressed_size
            raise

    def _plausible(self, pos: int) -> bool:
        """Whether the fields of a candidate _CANDIDATE matched agree with each other as every written chunk's do
        (its lengths, its times, its sizes): checked before any of its data is read, and fast, as a file can hold
        a candidate every few dozen bytes."""
        length, start, end, size, _, name_length = _FIELDS.unpack_from(self.data, pos + 1)
        data_start = _HEADER + _CHUNK_FIXED + 4 + name_length + 8
        (data_length,) = _LENGTH.unpack_from(self.data, pos + data_start - 8)  # _CANDIDATE saw those bytes
        return (length == data_start - _HEADER + data_length and pos + data_start + data_length <= self.size
                and start <= end and size <= MAX_CHUNK_BYTES and data_length <= _stored_bound(size))

    def _search(self, start: int) -> tuple[int, list[McapRecord], int] | None:
        """The first chunk at or after start that checks out: where it is, its records and where it ends. None if
        there is none, or (exhausted) the budget for checking candidates is spent."""
        for match in _CANDIDATE.finditer(self.data, start):
            pos = match.start()
            if not self._plausible(pos):
                continue
            head = _chunk_head(self.data, pos)  # cannot fail: _plausible checked what it would
            if self.budget <= 0:
                self.exhausted = True
                return None
            try:
                return pos, self._open(head, pos, head.data_length), pos + head.data_start + head.data_length
            except Unreadable:
                continue
        return None


def walk(data, open_chunks: bool = True) -> Iterator[McapRecord | Damage]:
    """Every readable record of an MCAP file's data section in order, a Damage for each stretch skipped.

    data is the whole file (bytes or an mmap); it must start with the MCAP magic. Walking ends at the
    data section's end record (the summary after it repeats what was read). With open_chunks False each
    chunk is yielded whole once its CRC holds: a check of the whole file without parsing every message.
    """
    yield from _Walk(data, open_chunks).records()


def walk_file(path: str | Path, open_chunks: bool = True) -> Iterator[McapRecord | Damage]:
    """walk() over a file, memory-mapped (recordings can be larger than is comfortable to read whole)."""
    with open(path, "rb") as f:
        if f.read(len(MAGIC)) != MAGIC:
            raise ValueError(f"{Path(path).name} is not an MCAP file (wrong magic bytes)")
        with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as data:
            yield from walk(data, open_chunks)
