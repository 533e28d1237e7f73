"""Reading recordings: a summary that never raises, and frames by index or in order.

Nothing in a file is believed further than it can be checked: the summary section is read without
opening a chunk, every chunk is read through salvage's checks (bounded decompression, CRC), and the
app's metadata is validated before any of it is used (a file can be edited, or made, by anyone).
"""

from __future__ import annotations

import base64
import errno
import heapq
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

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, ChunkIndex, Footer, Message, Metadata, MetadataIndex, Statistics
from mcap.stream_reader import StreamReader
from PIL import Image

from hulc2_app.record import schemas
from hulc2_app.record.recorder import RecordingError, frame_at, frame_time_ns
from hulc2_app.record.salvage import MAGIC, MAX_CHUNK_BYTES, Damage, Unreadable, chunk_records, read_chunk, walk_file
from hulc2_app.sim.observation import Frame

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


def _file_problem(path: Path) -> tuple[str | None, int]:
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


def _unusable(problem: str) -> str:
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
    problem, size = _file_problem(path)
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


def _read_index(f: BinaryIO, size: int) -> _Index:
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
            index = _read_index(f, size)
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
        problem = _unusable(unusable)
    rate = extra.get(schemas.TIMING_METADATA, {}).get("real_rate_hz")
    return RecordingSummary(
        str(path), metadata.get("recording_id"), frames, frames / (_control_hz(metadata.get("control_hz")) or _ASSUMED_HZ),
        size, counts, damaged=damaged, problem=problem, recovered=metadata.get("recovered") == "true",
        in_progress=in_progress, metadata=metadata, lost=lost, real_rate_hz=_number(rate, math.ulp(0.0), sys.float_info.max),
    )


def decode_jpeg(data: bytes) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(data)).convert("RGB"))


class Recording:
    """A finalised recording, read with random access by frame index.

    Frames are numbered 0..len-1 as they are in the file; in a recovered file whose middle was
    unreadable, the frames after a dropped stretch follow on (their log times keep the gap).
    Chunks are found through the summary's index and each is checked before anything in it is
    decoded (salvage.read_chunk, chunk_records): a flipped bit or a crafted chunk is an error, not
    garbage or gigabytes.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        name = self.path.name
        problem, _ = _file_problem(self.path)
        if problem is not None:  # nothing recovery could work on
            raise RecordingError(f"{name} cannot be opened: {problem}")
        summary = inspect(self.path)
        if summary.damaged:
            raise RecordingError(f"{name} is damaged ({summary.problem}); run `hulc2-app recover {self.path}` "
                                 "to keep every complete second of it")
        unusable = metadata_problem(summary.metadata)
        if unusable:  # the file is as it was written: recovery copies metadata as it is, so it is no advice here
            raise RecordingError(f"{name} cannot be opened: {_unusable(unusable)}; its data is intact (Foxglove can "
                                 "show it), but the app cannot number its frames without that")
        times = timing(summary.metadata)
        if times is None:
            raise RecordingError(f"{name} has no readable {schemas.METADATA_NAME} metadata (not a recording of this "
                                 "app, or that record was damaged); Foxglove can still show it")
        self.summary = summary
        self.metadata = summary.metadata
        self.start_ns, self.control_hz = times
        self.cameras = json.loads(self.metadata.get("cameras", "{}"))
        self.lost = sorted(summary.lost)
        self._file = open(self.path, "rb")
        try:
            self._size = os.fstat(self._file.fileno()).st_size
            index = _read_index(self._file, self._size)
        except Exception as exc:  # noqa: BLE001 - changed since it was inspected a moment ago
            self._file.close()
            raise RecordingError(f"{name} changed while it was being opened ({type(exc).__name__}); try again") from exc
        self._chunks = sorted(index.chunks, key=lambda c: (c.message_start_time, c.chunk_start_offset))
        # the chunks' time spans as arrays: finding a frame's chunks is one vectorised test, not a loop over thousands
        self._chunk_times = np.array([(c.message_start_time, c.message_end_time) for c in self._chunks], np.int64).reshape(-1, 2)
        self._topics = {c.id: c.topic for c in index.channels.values()}

    def __len__(self) -> int:
        return self.summary.frames

    @property
    def recording_id(self) -> str:
        return self.metadata["recording_id"]

    def _recorded(self, index: int) -> int:
        """The frame number at recording time of the index-th frame in the file."""
        for first, count in self.lost:
            if index >= first:
                index += count
        return index

    def _index(self, recorded: int) -> int:
        return recorded - sum(count for first, count in self.lost if recorded >= first + count)

    def _time(self, index: int) -> int:
        return frame_time_ns(self.start_ns, self._recorded(index), self.control_hz)

    def _frame_of(self, log_time: int) -> int:
        return self._index(frame_at(self.start_ns, log_time, self.control_hz))

    def _damaged(self, reason: str) -> RecordingError:
        return RecordingError(f"{self.path.name} is damaged {reason}; run `hulc2-app recover {self.path}` to keep "
                              "every readable second of it")

    def _messages(self, topics: set[str], start: int | None = None, stop: int | None = None
                  ) -> Iterator[tuple[str, Message]]:
        """(topic, message) for the messages on topics logged in [start, stop), in log-time order (as mcap's reader
        gives them: chunks are merged, so ones that overlap in time still come in order). Unreadable on a bad chunk."""
        channels = {cid for cid, topic in self._topics.items() if topic in topics}
        span = np.ones(len(self._chunks), bool)
        if start is not None:
            span &= self._chunk_times[:, 1] >= start
        if stop is not None:
            span &= self._chunk_times[:, 0] < stop
        chunks = [c for c in (self._chunks[i] for i in np.flatnonzero(span))
                  if not c.message_index_offsets or channels & c.message_index_offsets.keys()]
        pending: list[tuple[int, int, int, str, Message]] = []  # log time, chunk, place in it: the order to give them
        for order, entry in enumerate(chunks):
            while pending and pending[0][0] < entry.message_start_time:  # no later chunk holds anything before these
                yield heapq.heappop(pending)[3:]
            for place, record in enumerate(chunk_records(read_chunk(self._file, entry.chunk_start_offset, self._size))):
                if (isinstance(record, Message) and record.channel_id in channels
                        and (start is None or record.log_time >= start) and (stop is None or record.log_time < stop)):
                    heapq.heappush(pending, (record.log_time, order, place, self._topics[record.channel_id], record))
        while pending:
            yield heapq.heappop(pending)[3:]

    def iter_frames(self, start: int = 0, stop: int | None = None, images: bool = True) -> Iterator[Frame]:
        """Frames start..stop-1 in order, each a dict like an observation plus rel, abs and source."""
        stop = len(self) if stop is None else stop
        if not (0 <= start <= stop <= len(self)):
            raise IndexError(f"frames {start}..{stop} are outside this recording's 0..{len(self)}")
        if start == stop:
            return
        topics = {schemas.ROBOT_OBS, schemas.SCENE_OBS, schemas.ACTION, schemas.SIM_STATE}
        if images:
            topics |= {schemas.STATIC_IMAGE, schemas.GRIPPER_IMAGE}
        self._read_up_to = start - 1
        try:
            yield from self._frames(topics, start, stop)
        except (IndexError, RecordingError):
            raise
        except Exception as exc:  # noqa: BLE001 - a corrupt chunk: say so instead of a decoder traceback
            where = f"after frame {self._read_up_to}" if self._read_up_to >= 0 else "at its start"
            raise self._damaged(f"{where} ({exc.reason if isinstance(exc, Unreadable) else type(exc).__name__})") from exc

    def _frames(self, topics: set[str], start: int, stop: int) -> Iterator[Frame]:
        current: dict | None = None
        for topic, message in self._messages(topics, self._time(start), self._time(stop - 1) + 1):
            frame = self._frame_of(message.log_time)
            if current is None or current["frame"] != frame:
                if current is not None:
                    yield current
                current = {"frame": frame}
                self._read_up_to = frame  # chunks hold whole frames: damage found later lies after it
            try:
                _decode_into(current, topic, message.data)
            except Exception as exc:  # noqa: BLE001 - its chunk checked out: the message was written like that
                raise RecordingError(f"{self.path.name}: frame {frame}'s {topic} message is malformed "
                                     f"({type(exc).__name__}); its checksum holds, so it was written that way and "
                                     "recovery cannot change it") from exc
        if current is not None:
            yield current

    def frame(self, index: int, images: bool = True) -> Frame:
        """One frame by index (0-based)."""
        if not 0 <= index < len(self):
            raise IndexError(f"frame {index} is outside this recording's 0..{len(self) - 1}")
        found = next(self.iter_frames(index, index + 1, images), None)
        if found is None:  # the summary counts a frame the chunks do not hold
            raise self._damaged(f"(frame {index} is not where its summary says)")
        return found

    def events(self) -> list[dict]:
        """The recording's events; their frame fields numbered as the frames are.

        An event message that is not a JSON object is skipped and the rest are kept: events only annotate
        the frames, so one bad event must not stop a recording being opened, replayed or annotated.
        """
        events = []
        try:
            for _, message in self._messages({schemas.EVENTS}):
                try:
                    event = json.loads(message.data)
                except ValueError:  # not JSON (or not text at all)
                    continue
                if isinstance(event, dict):
                    events.append(event)
        except Unreadable as exc:
            raise self._damaged(f"({exc.reason})") from exc
        for event in events if self.lost else ():
            for key in ("frame", "start_frame", "end_frame"):
                if isinstance(event.get(key), int):
                    event[key] = self._index(event[key])
        return events

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> Recording:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _decode_into(frame: Frame, topic: str, data: bytes) -> None:
    if topic in (schemas.STATIC_IMAGE, schemas.GRIPPER_IMAGE):
        image = schemas.CompressedImage()
        image.ParseFromString(data)
        frame["rgb_static" if topic == schemas.STATIC_IMAGE else "rgb_gripper"] = decode_jpeg(image.data)
        return
    message = json.loads(data)
    if topic == schemas.ROBOT_OBS:
        frame["robot_obs"] = np.array(message["values"])
    elif topic == schemas.SCENE_OBS:
        frame["scene_obs"] = np.array(message["values"])
    elif topic == schemas.ACTION:
        frame["rel"], frame["abs"], frame["source"] = np.array(message["rel"]), np.array(message["abs"]), message["source"]
    elif topic == schemas.SIM_STATE:
        frame["state"] = np.frombuffer(base64.b64decode(message["state"]), dtype=np.float64).copy()
