"""What a recording file holds, without opening a chunk: a summary that never raises (inspect), the app's
metadata checked before any of it is used, and the summary section's index the reader seeks by.

Nothing in a file is believed further than it can be checked: the summary section is read without
opening a chunk, damage is found by salvage's walk, and the metadata is validated (a file can be edited, or made,
by anyone).
"""


from __future__ import annotations

import errno
import io
import json
import math
import os
import stat
import sys
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, ChunkIndex, Footer, Metadata, MetadataIndex, Statistics
from mcap.stream_reader import StreamReader

from hulc2_app.record import schemas
from hulc2_app.record.recorder import frame_at
from hulc2_app.record.salvage import MAGIC, MAX_CHUNK_BYTES, Damage, walk_file

# The app records at 15 Hz; a rate outside this range is no recording's, and would make frame times overflow
# (1e-300 Hz) or frames shorter than the simulation's step.
CONTROL_HZ_RANGE = (1.0, 1000.0)
_ASSUMED_HZ = 15.0  # the app's rate: what a summary's duration assumes for a file without a usable one
_START_NS_LIMIT = 2**64  # MCAP log times are unsigned 64-bit
_SHOWN_CHARS = 40  # of a bad metadata value, quoted back to the user
_FOOTER_RECORD = 1 + 8 + 8 + 8 + 4  # opcode, length, summary start, summary offset start, summary CRC
_NOT_FOUND = "file not found"


def path_problem(path: Path) -> str | None:
    """Why a path is not a regular file that can be looked at (missing, a symlink loop, a broken link, a folder,
    no permission), or None."""
    try:
        info = path.stat()
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            return "a symlink loop (the link leads back to itself); fix or remove the link"
        if exc.errno == errno.ENOENT and path.is_symlink():
            return f"a broken symlink (it points to {os.readlink(path)}, which does not exist)"
        if exc.errno == errno.ENOENT:
            return _NOT_FOUND
        return f"cannot read the file ({exc.strerror or exc}); check its permissions"
    return None if stat.S_ISREG(info.st_mode) else "not a file (a folder?)"


def file_problem(path: Path) -> tuple[str | None, int]:
    """Why a path is not an MCAP file at all (path_problem, empty, wrong magic), or None; and its size."""
    problem = path_problem(path)
    if problem is not None:
        return problem, 0
    try:
        with open(path, "rb") as f:
            size = os.fstat(f.fileno()).st_size
            head = f.read(len(MAGIC))
    except OSError as exc:
        return f"cannot read the file ({exc.strerror or exc}); check its permissions", 0
    if size == 0:
        return "empty file", 0
    return (None if head == MAGIC else "not an MCAP file (wrong magic bytes)"), size


def _shown(text: str) -> str:
    return repr(text if len(text) <= _SHOWN_CHARS else text[:_SHOWN_CHARS] + "...")


def _number(text: str | None, low: float, high: float) -> float | None:
    """The number a metadata string gives (metadata is only text from a file), None unless it lies in [low, high]."""
    try:
        value = float(text)
    except (TypeError, ValueError):
        return None
    return value if low <= value <= high else None  # NaN fails both


def _control_hz(text: str | None) -> float | None:
    """The control rate a metadata string gives, None unless it is a number in CONTROL_HZ_RANGE."""
    return _number(text, *CONTROL_HZ_RANGE)


def _start_ns(text: str | None) -> int | None:
    """The start time a metadata string gives, None unless it is a whole number of nanoseconds MCAP can hold."""
    if text is None or not (text.isascii() and text.isdigit()):  # isdigit alone takes superscripts int() refuses
        return None
    value = int(text)
    return value if value < _START_NS_LIMIT else None


def timing(metadata: dict[str, str]) -> tuple[int, float] | None:
    """A recording's start time and control rate from its metadata: what frame numbers are computed from. None if
    either is missing or unusable."""
    start, hz = _start_ns(metadata.get("start_ns")), _control_hz(metadata.get("control_hz"))
    return None if start is None or hz is None else (start, hz)


def metadata_problem(metadata: dict[str, str]) -> str | None:
    """What makes a recording's app metadata unusable, for the user; None if nothing does, or if there is none
    (a file this app did not record, reported as that)."""
    if not metadata:
        return None
    problems = []
    if not metadata.get("recording_id"):
        problems.append("recording_id is missing")
    start, hz = metadata.get("start_ns"), metadata.get("control_hz")
    if start is None:
        problems.append("start_ns is missing")
    elif _start_ns(start) is None:
        problems.append(f"start_ns {_shown(start)} is not a whole number of nanoseconds")
    low, high = CONTROL_HZ_RANGE
    if hz is None:
        problems.append("control_hz is missing")
    elif _control_hz(hz) is None:
        problems.append(f"control_hz {_shown(hz)} is not a rate from {low:g} to {high:g} Hz")
    if "cameras" in metadata:
        try:
            cameras = json.loads(metadata["cameras"])
        except ValueError:
            cameras = None
        if not isinstance(cameras, dict):
            problems.append(f"cameras {_shown(metadata['cameras'])} is not a JSON object")
    return "; ".join(problems) or None


def unusable_text(problem: str) -> str:
    return f"its {schemas.METADATA_NAME} metadata is unusable ({problem})"


@dataclass
class RecordingSummary:
    """What the Recordings view and `hulc2-app info` show about a file."""

    path: str
    recording_id: str | None
    frames: int
    duration_s: float
    size_bytes: int
    channels: dict[str, int] = field(default_factory=dict)
    damaged: bool = False
    problem: str | None = None  # the damage if damaged, else what makes its metadata unusable (None: nothing)
    recovered: bool = False
    in_progress: bool = False
    metadata: dict[str, str] = field(default_factory=dict)
    lost: list[tuple[int, int]] = field(default_factory=list)  # (first frame, count) dropped by recovery
    real_rate_hz: float | None = None  # frames per wall-clock second while recording (None: not known)

    @property
    def control_hz(self) -> float | None:
        """The recording's control rate, None if its metadata lacks a usable one (see CONTROL_HZ_RANGE)."""
        return _control_hz(self.metadata.get("control_hz"))

    @property
    def jumps(self) -> list[int]:
        """Frames (numbered as in the file) after which a recovered recording skips a dropped stretch."""
        before = 0
        out = []
        for first, count in sorted(self.lost):
            out.append(first - 1 - before)
            before += count
        return out

    def to_dict(self) -> dict:
        out = dict(self.__dict__)
        out["metadata"] = {k: v for k, v in self.metadata.items() if k != "cameras"}
        return out


def _describe(damage: Damage, last_frame: int | None) -> str:
    """A damaged stretch for the user: what, where in the file, and after which frame."""
    where = f"after frame {last_frame}" if last_frame is not None else "before the first frame"
    rest = "" if damage.end in (None, damage.start) else f"; readable again from byte {damage.end}"
    return f"{damage.reason} at byte {damage.start}, {where}{rest}"


def _scan(path: Path) -> tuple[dict[str, str], dict[str, int], str | None]:
    """Read a file record by record, past damage (no index needed): metadata, messages per topic, and
    what is wrong with it, with the frames where it is."""
    metadata: dict[str, str] = {}
    counts: dict[str, int] = {}
    topics: dict[int, str] = {}
    problems = []
    for record in walk_file(path):
        if isinstance(record, Damage):
            frames = counts.get(schemas.ROBOT_OBS, 0)
            problems.append(_describe(record, frames - 1 if frames else None))
            continue
        kind = type(record).__name__
        if kind == "Metadata" and record.name == schemas.METADATA_NAME:
            metadata = dict(record.metadata)
        elif kind == "Channel":
            topics[record.id] = record.topic
        elif kind == "Message":
            topic = topics.get(record.channel_id, "?")
            counts[topic] = counts.get(topic, 0) + 1
    return metadata, counts, "; ".join(problems) or None


def _damage(path: Path, metadata: dict[str, str]) -> str | None:
    """What is damaged in a file whose summary is intact, chunk by chunk (CRCs only, no message parsed),
    with the frame after which each damage lies."""
    times = timing(metadata)
    last_frame, problems = None, []
    for record in walk_file(path, open_chunks=False):
        if isinstance(record, Damage):
            problems.append(_describe(record, last_frame))
        elif type(record).__name__ == "Chunk" and times is not None:
            start_ns, control_hz = times
            last_frame = frame_at(start_ns, record.message_end_time, control_hz)
    return "; ".join(problems) or None


def _unreadable(path: Path, size: int, in_progress: bool, problem: str) -> RecordingSummary:
    return RecordingSummary(str(path), None, 0, 0.0, size, damaged=True, problem=problem, in_progress=in_progress)


def inspect(path: str | Path, verify: bool = False) -> RecordingSummary:
    """Summarise a recording; damaged, truncated, unreadable and non-MCAP files are reported, never raised.

    Without verify only the summary section is read (fast, catches truncation); verify also
    decompresses every chunk and checks its CRC (catches corruption inside the file).
    """
    path = Path(path)
    in_progress = path.name.endswith(schemas.PART_SUFFIX)
    problem, size = file_problem(path)
    if problem is not None:
        return _unreadable(path, size, in_progress, problem)
    try:
        return _summarise(path, size, in_progress, verify)
    except OSError as exc:
        return _unreadable(path, 0, in_progress, f"cannot read the file ({exc.strerror or exc}); check its permissions")


@dataclass
class _Index:
    """What a finished file's summary section says, read without opening (so without decompressing) any chunk."""

    channels: dict[int, Channel]
    chunks: list[ChunkIndex]
    counts: dict[int, int]  # channel id -> messages
    metadata: dict[str, dict[str, str]]


def _records_at(f: BinaryIO, offset: int) -> Iterator:
    """Records from offset on, chunks returned whole (never decompressed) and none larger than any chunk may be."""
    f.seek(offset)
    return StreamReader(f, skip_magic=True, emit_chunks=True, record_size_limit=MAX_CHUNK_BYTES).records


def read_index(f: BinaryIO, size: int) -> _Index:
    """The summary section of an open file of `size` bytes; ValueError (or a record decoder's error) if it has none
    or it is unreadable."""
    if size < 2 * len(MAGIC) + _FOOTER_RECORD:
        raise ValueError("too short to have a summary")
    f.seek(size - _FOOTER_RECORD - len(MAGIC))
    tail = f.read()
    if tail[0] != Opcode.FOOTER or tail[-len(MAGIC):] != MAGIC:
        raise ValueError("no footer")
    footer = Footer.read(ReadDataStream(io.BytesIO(tail[1 + 8:-len(MAGIC)])))  # past its opcode and length
    if not len(MAGIC) < footer.summary_start < size:
        raise ValueError("no summary section")
    index, statistics, metadata_at = _Index({}, [], {}, {}), None, []
    for record in _records_at(f, footer.summary_start):
        if isinstance(record, Statistics):
            statistics = record
        elif isinstance(record, Channel):
            index.channels[record.id] = record
        elif isinstance(record, ChunkIndex):
            index.chunks.append(record)
        elif isinstance(record, MetadataIndex):
            metadata_at.append(record.offset)
        elif isinstance(record, Footer):
            break
    if statistics is None:
        raise ValueError("no statistics in the summary")
    index.counts = dict(statistics.channel_message_counts)
    for offset in metadata_at:
        record = next(_records_at(f, offset))
        if not isinstance(record, Metadata):
            raise ValueError(f"the summary points at byte {offset} for metadata, which is not there")
        index.metadata[record.name] = dict(record.metadata)
    return index


def _oversized(index: _Index) -> str | None:
    """A summary whose chunk index declares a chunk past the bound: its file is damaged (or made to hurt)."""
    sizes = [c.uncompressed_size for c in index.chunks if c.uncompressed_size > MAX_CHUNK_BYTES]
    if not sizes:
        return None
    return (f"the summary says a chunk holds {max(sizes):,} bytes, more than the {MAX_CHUNK_BYTES >> 20} MiB any "
            "recording holds (damage or a decompression bomb; not decoded)")


def _summarise(path: Path, size: int, in_progress: bool, verify: bool) -> RecordingSummary:
    metadata, counts, problem, extra = {}, {}, None, {}
    try:
        with open(path, "rb") as f:
            index = read_index(f, size)
        extra = index.metadata
        metadata = extra.get(schemas.METADATA_NAME, {})
        topics = {c.id: c.topic for c in index.channels.values()}
        counts = {topics[cid]: n for cid, n in index.counts.items()}
        problem = _oversized(index)
        if verify:
            problem = "; ".join(p for p in (problem, _damage(path, metadata)) if p) or None
    except OSError:
        raise
    except Exception:  # noqa: BLE001 - no readable summary: truncated or corrupt, scan what is there
        metadata, counts, problem = _scan(path)
        problem = problem or "the file has no summary (it was not closed)"
    frames = counts.get(schemas.ROBOT_OBS, 0)
    try:
        lost = [(int(a), int(n)) for a, n in json.loads(extra.get(schemas.RECOVERY_METADATA, {}).get("lost", "[]"))]
    except (ValueError, TypeError):
        lost, problem = [], problem or "its recovery record is unreadable"
    damaged = problem is not None
    unusable = metadata_problem(metadata)
    if not damaged and unusable:  # not damage: the file is as it was written, recovery would copy it as it is
        problem = unusable_text(unusable)
    rate = extra.get(schemas.TIMING_METADATA, {}).get("real_rate_hz")
    return RecordingSummary(
        str(path), metadata.get("recording_id"), frames, frames / (_control_hz(metadata.get("control_hz")) or _ASSUMED_HZ),
        size, counts, damaged=damaged, problem=problem, recovered=metadata.get("recovered") == "true",
        in_progress=in_progress, metadata=metadata, lost=lost, real_rate_hz=_number(rate, math.ulp(0.0), sys.float_info.max),
    )


