"""Reading an MCAP file record by record past damage: what recovery keeps and verification reports.

mcap's StreamReader stops at the first unreadable byte, which would throw away every intact second
after a flipped bit. Our recordings are a flat sequence of top-level records (header, metadata, one
zstd chunk per second followed by its message indexes), so a damaged stretch can be stepped over:
after a record that does not parse, the next good chunk is found by scanning for a chunk record
whose data decompresses and matches its CRC (a check no random bytes pass).
"""

from __future__ import annotations

import io
import mmap
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from mcap.exceptions import EndOfFile
from mcap.opcode import Opcode
from mcap.records import McapRecord
from mcap.stream_reader import CRCValidationError, StreamReader, get_chunk_data_stream

MAGIC = b"\x89MCAP0\r\n"
_OPCODES = {int(op) for op in Opcode}
_HEADER = 9  # opcode (1 byte) + record length (8 bytes)
_CHUNK_FIXED = 8 + 8 + 8 + 4  # start time, end time, uncompressed size, CRC: then the compression string
_COMPRESSIONS = (b"", b"zstd", b"lz4")


@dataclass(frozen=True)
class Damage:
    """An unreadable stretch of a file: from byte `start` to the next readable chunk (None: the end)."""

    start: int
    end: int | None
    reason: str


def _reason(exc: Exception, cut_off: bool) -> str:
    if cut_off:
        return "the file ends inside a record (it was cut off)"
    if isinstance(exc, CRCValidationError):
        return "a chunk's checksum does not match its bytes (the file was changed on disk)"
    return f"unreadable bytes ({type(exc).__name__}: {exc})" if str(exc) else f"unreadable bytes ({type(exc).__name__})"


class _Unreadable(Exception):
    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


def _parse(data, pos: int, open_chunks: bool = True) -> tuple[list[McapRecord], int]:
    """The records of the top-level record at pos (a chunk's inner records, or with open_chunks False the
    chunk itself once its CRC is checked), and where the next record begins."""
    size = len(data)
    if pos + _HEADER > size:
        raise _Unreadable(_reason(EndOfFile(), cut_off=True))
    opcode = data[pos]
    (length,) = struct.unpack_from("<Q", data, pos + 1)
    end = pos + _HEADER + length
    if opcode not in _OPCODES:
        raise _Unreadable(f"unreadable bytes (no MCAP record starts at byte {pos})")
    if end > size:
        raise _Unreadable(_reason(EndOfFile(), cut_off=True))
    reader = StreamReader(io.BytesIO(data[pos:end]), skip_magic=True, validate_crcs=True, record_size_limit=None,
                          emit_chunks=not open_chunks)
    records: list[McapRecord] = []
    try:
        for record in reader.records:
            if not open_chunks and opcode == Opcode.CHUNK:
                get_chunk_data_stream(record, validate_crc=True)  # decompress and check, parse nothing
            records.append(record)
    except EndOfFile:
        pass  # the one record was read: the reader looked for the next
    except Exception as exc:  # noqa: BLE001 - decoders raise many kinds; any of them means unreadable
        raise _Unreadable(_reason(exc, cut_off=False)) from exc
    if not records and opcode != Opcode.DATA_END:
        raise _Unreadable(f"unreadable bytes (a record at byte {pos} does not parse)")
    return records, end


def _looks_like_chunk(data, pos: int) -> bool:
    start = pos + _HEADER + _CHUNK_FIXED
    if start + 4 > len(data):
        return False
    (length,) = struct.unpack_from("<Q", data, pos + 1)
    (name_length,) = struct.unpack_from("<I", data, start)
    return pos + _HEADER + length <= len(data) and data[start + 4:start + 4 + name_length] in _COMPRESSIONS


def next_chunk(data, start: int) -> int | None:
    """Offset of the first readable chunk record at or after start, or None."""
    pos = data.find(bytes([Opcode.CHUNK]), start)
    while pos != -1:
        if _looks_like_chunk(data, pos):
            try:
                _parse(data, pos)
                return pos
            except _Unreadable:
                pass
        pos = data.find(bytes([Opcode.CHUNK]), pos + 1)
    return None


def walk(data, open_chunks: bool = True) -> Iterator[McapRecord | Damage]:
    """Every readable record of an MCAP file's data section in order, a Damage for each stretch skipped.

    data is the whole file (bytes or an mmap); it must start with the MCAP magic. Walking ends at the
    data section's end record (the summary after it repeats what was read). With open_chunks False each
    chunk is yielded whole once its CRC holds: a check of the whole file without parsing every message.
    """
    pos = len(MAGIC)
    while pos < len(data):
        try:
            records, end = _parse(data, pos, open_chunks)
        except _Unreadable as exc:
            following = next_chunk(data, pos + 1)
            yield Damage(pos, following, exc.reason)
            if following is None:
                return
            pos = following
            continue
        if data[pos] == Opcode.DATA_END:
            return
        yield from records
        pos = end


def walk_file(path: str | Path, open_chunks: bool = True) -> Iterator[McapRecord | Damage]:
    """walk() over a file, memory-mapped (recordings can be larger than is comfortable to read whole)."""
    with open(path, "rb") as f:
        if f.read(len(MAGIC)) != MAGIC:
            raise ValueError(f"{Path(path).name} is not an MCAP file (wrong magic bytes)")
        with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as data:
            yield from walk(data, open_chunks)
