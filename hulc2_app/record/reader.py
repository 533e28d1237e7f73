"""Reading recordings: a summary that never raises, and frames by index or in order."""

from __future__ import annotations

import base64
import io
import json
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from mcap.reader import SeekingReader
from PIL import Image

from hulc2_app.record import schemas
from hulc2_app.record.recorder import RecordingError, frame_at, frame_time_ns
from hulc2_app.record.salvage import MAGIC, Damage, walk_file
from hulc2_app.sim.observation import Frame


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
    problem: str | None = None
    recovered: bool = False
    in_progress: bool = False
    metadata: dict[str, str] = field(default_factory=dict)
    lost: list[tuple[int, int]] = field(default_factory=list)  # (first frame, count) dropped by recovery
    real_rate_hz: float | None = None  # frames per wall-clock second while recording (None: not known)

    @property
    def control_hz(self) -> float | None:
        """The recording's control rate, None if its metadata lacks a usable one."""
        return _number(self.metadata.get("control_hz"))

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
    rest = "" if damage.end is None else f"; readable again from byte {damage.end}"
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
    start_ns, hz = metadata.get("start_ns", ""), _number(metadata.get("control_hz"))
    last_frame, problems = None, []
    for record in walk_file(path, open_chunks=False):
        if isinstance(record, Damage):
            problems.append(_describe(record, last_frame))
        elif type(record).__name__ == "Chunk" and start_ns.isdigit() and hz:
            last_frame = frame_at(int(start_ns), record.message_end_time, hz)
    return "; ".join(problems) or None


def _number(text: str | None) -> float | None:
    """A positive finite number from a metadata string, or None (metadata is only text from a file)."""
    try:
        value = float(text)
    except (TypeError, ValueError):
        return None
    return value if 0 < value < float("inf") else None


def _unreadable(path: Path, size: int, in_progress: bool, problem: str) -> RecordingSummary:
    return RecordingSummary(str(path), None, 0, 0.0, size, damaged=True, problem=problem, in_progress=in_progress)


def inspect(path: str | Path, verify: bool = False) -> RecordingSummary:
    """Summarise a recording; damaged, truncated, unreadable and non-MCAP files are reported, never raised.

    Without verify only the summary section is read (fast, catches truncation); verify also
    decompresses every chunk and checks its CRC (catches corruption inside the file).
    """
    path = Path(path)
    in_progress = path.name.endswith(schemas.PART_SUFFIX)
    try:
        if not path.is_file():
            return _unreadable(path, 0, in_progress, "not a file (a folder?)" if path.exists() else "file not found")
        size = path.stat().st_size
        with open(path, "rb") as f:
            if f.read(len(MAGIC)) != MAGIC:
                return _unreadable(path, size, in_progress,
                                   "empty file" if size == 0 else "not an MCAP file (wrong magic bytes)")
        return _summarise(path, size, in_progress, verify)
    except OSError as exc:
        return _unreadable(path, 0, in_progress, f"cannot read the file ({exc.strerror or exc}); check its permissions")


def _summarise(path: Path, size: int, in_progress: bool, verify: bool) -> RecordingSummary:
    metadata, counts, problem, extra = {}, {}, None, {}
    try:
        with open(path, "rb") as f:
            reader = SeekingReader(f)
            summary = reader.get_summary()
            if summary is None or summary.statistics is None:
                raise ValueError("no summary section")
            extra = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
            metadata = extra.get(schemas.METADATA_NAME, {})
            topics = {c.id: c.topic for c in summary.channels.values()}
            counts = {topics[cid]: n for cid, n in summary.statistics.channel_message_counts.items()}
        if verify:
            problem = _damage(path, metadata)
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
    rate = extra.get(schemas.TIMING_METADATA, {}).get("real_rate_hz")
    return RecordingSummary(
        str(path), metadata.get("recording_id"), frames, frames / (_number(metadata.get("control_hz")) or 15.0), size, counts,
        damaged=problem is not None, problem=problem, recovered=metadata.get("recovered") == "true",
        in_progress=in_progress, metadata=metadata, lost=lost, real_rate_hz=_number(rate),
    )


def decode_jpeg(data: bytes) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(data)).convert("RGB"))


class Recording:
    """A finalised recording, read with random access by frame index.

    Frames are numbered 0..len-1 as they are in the file; in a recovered file whose middle was
    unreadable, the frames after a dropped stretch follow on (their log times keep the gap).
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        summary = inspect(self.path)
        if summary.damaged:
            raise RecordingError(
                f"{self.path.name} is damaged ({summary.problem}); run `hulc2-app recover {self.path}` "
                "to keep every complete second of it"
            )
        if summary.control_hz is None or not {"start_ns", "recording_id"} <= summary.metadata.keys():
            raise RecordingError(f"{self.path.name} has no readable {schemas.METADATA_NAME} metadata (not a "
                                 "recording of this app, or that record was damaged); Foxglove can still show it")
        self.summary = summary
        self.metadata = summary.metadata
        self.control_hz = summary.control_hz
        self.start_ns = int(self.metadata["start_ns"])
        self.cameras = json.loads(self.metadata.get("cameras", "{}"))
        self.lost = sorted(summary.lost)
        self._file = open(self.path, "rb")
        self._reader = SeekingReader(self._file, validate_crcs=True)  # a flipped bit is an error, not garbage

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

    def iter_frames(self, start: int = 0, stop: int | None = None, images: bool = True) -> Iterator[Frame]:
        """Frames start..stop-1 in order, each a dict like an observation plus rel, abs and source."""
        stop = len(self) if stop is None else stop
        if not (0 <= start <= stop <= len(self)):
            raise IndexError(f"frames {start}..{stop} are outside this recording's 0..{len(self)}")
        if start == stop:
            return
        topics = [schemas.ROBOT_OBS, schemas.SCENE_OBS, schemas.ACTION, schemas.SIM_STATE]
        if images:
            topics += [schemas.STATIC_IMAGE, schemas.GRIPPER_IMAGE]
        self._read_up_to = start - 1
        try:
            yield from self._frames(topics, start, stop)
        except (IndexError, RecordingError):
            raise
        except Exception as exc:  # noqa: BLE001 - a corrupt chunk: say so instead of a decoder traceback
            raise RecordingError(
                f"{self.path.name} is damaged after frame {self._read_up_to} ({type(exc).__name__}); run "
                f"`hulc2-app recover {self.path}` to keep every readable second of it"
            ) from exc

    def _frames(self, topics: list[str], start: int, stop: int) -> Iterator[Frame]:
        current: dict | None = None
        for _, channel, message in self._reader.iter_messages(
            topics=topics, starting_at=self._time(start), ending_before=self._time(stop - 1) + 1,
        ):
            frame = self._frame_of(message.log_time)
            if current is None or current["frame"] != frame:
                if current is not None:
                    yield current
                current = {"frame": frame}
                self._read_up_to = frame  # chunks hold whole frames: damage found later lies after it
            _decode_into(current, channel.topic, message.data)
        if current is not None:
            yield current

    def frame(self, index: int, images: bool = True) -> Frame:
        """One frame by index (0-based)."""
        if not 0 <= index < len(self):
            raise IndexError(f"frame {index} is outside this recording's 0..{len(self) - 1}")
        return next(self.iter_frames(index, index + 1, images))

    def events(self) -> list[dict]:
        """The recording's events; their frame fields numbered as the frames are."""
        events = [json.loads(m.data) for _, _, m in self._reader.iter_messages(topics=[schemas.EVENTS])]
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
