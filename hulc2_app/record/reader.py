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
from mcap.stream_reader import StreamReader
from PIL import Image

from hulc2_app.record import schemas
from hulc2_app.record.recorder import RecordingError, frame_time_ns

MAGIC = b"\x89MCAP0\r\n"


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

    def to_dict(self) -> dict:
        out = dict(self.__dict__)
        out["metadata"] = {k: v for k, v in self.metadata.items() if k != "cameras"}
        return out


def _metadata_from_stream(path: Path) -> tuple[dict[str, str], dict[str, int], str | None]:
    """Scan a file record by record (no index needed): metadata, messages per topic, first error."""
    metadata: dict[str, str] = {}
    counts: dict[str, int] = {}
    topics: dict[int, str] = {}
    problem = None
    with open(path, "rb") as f:
        try:
            for record in StreamReader(f, validate_crcs=True).records:
                kind = type(record).__name__
                if kind == "Metadata" and record.name == schemas.METADATA_NAME:
                    metadata = dict(record.metadata)
                elif kind == "Channel":
                    topics[record.id] = record.topic
                elif kind == "Message":
                    topic = topics.get(record.channel_id, "?")
                    counts[topic] = counts.get(topic, 0) + 1
        except Exception as exc:  # noqa: BLE001 - any decoding failure marks the file damaged
            problem = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
    return metadata, counts, problem


def inspect(path: str | Path, verify: bool = False) -> RecordingSummary:
    """Summarise a recording; damaged, truncated and non-MCAP files are reported, never raised.

    Without verify only the summary section is read (fast, catches truncation); verify also
    decompresses every chunk and checks its CRC (catches corruption inside the file).
    """
    path = Path(path)
    size = path.stat().st_size if path.exists() else 0
    in_progress = path.name.endswith(schemas.PART_SUFFIX)
    base = RecordingSummary(str(path), None, 0, 0.0, size, in_progress=in_progress)
    if not path.is_file():
        base.damaged, base.problem = True, "file not found"
        return base
    with open(path, "rb") as f:
        if f.read(len(MAGIC)) != MAGIC:
            base.damaged, base.problem = True, "not an MCAP file (wrong magic bytes)"
            return base
    metadata, counts, problem = {}, {}, None
    try:
        with open(path, "rb") as f:
            reader = SeekingReader(f)
            summary = reader.get_summary()
            if summary is None or summary.statistics is None:
                raise ValueError("no summary section")
            metadata = next((dict(m.metadata) for m in reader.iter_metadata() if m.name == schemas.METADATA_NAME), {})
            topics = {c.id: c.topic for c in summary.channels.values()}
            counts = {topics[cid]: n for cid, n in summary.statistics.channel_message_counts.items()}
        if verify:
            problem = _metadata_from_stream(path)[2]
    except Exception:  # noqa: BLE001 - no readable summary: truncated or corrupt, scan what is there
        metadata, counts, problem = _metadata_from_stream(path)
        problem = problem or "the file has no summary (it was not closed)"
    frames = counts.get(schemas.ROBOT_OBS, 0)
    hz = float(metadata.get("control_hz", "15") or 15)
    return RecordingSummary(
        str(path), metadata.get("recording_id"), frames, frames / hz, size, counts,
        damaged=problem is not None, problem=problem, recovered=metadata.get("recovered") == "true",
        in_progress=in_progress, metadata=metadata,
    )


def decode_jpeg(data: bytes) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(data)).convert("RGB"))


class Recording:
    """A finalised recording, read with random access by frame index."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        summary = inspect(self.path)
        if summary.damaged:
            raise RecordingError(
                f"{self.path.name} is damaged ({summary.problem}); run `hulc2-app recover {self.path}` "
                "to keep every complete second of it"
            )
        self.summary = summary
        self.metadata = summary.metadata
        self.control_hz = float(self.metadata["control_hz"])
        self.start_ns = int(self.metadata["start_ns"])
        self.cameras = json.loads(self.metadata.get("cameras", "{}"))
        self._file = open(self.path, "rb")
        self._reader = SeekingReader(self._file)

    def __len__(self) -> int:
        return self.summary.frames

    @property
    def recording_id(self) -> str:
        return self.metadata["recording_id"]

    def _frame_of(self, log_time: int) -> int:
        return int(round((log_time - self.start_ns) * self.control_hz / 1e9))

    def iter_frames(self, start: int = 0, stop: int | None = None, images: bool = True) -> Iterator[dict]:
        """Frames start..stop-1 in order, each a dict like an observation plus rel, abs and source."""
        stop = len(self) if stop is None else stop
        if not (0 <= start <= stop <= len(self)):
            raise IndexError(f"frames {start}..{stop} are outside this recording's 0..{len(self)}")
        if start == stop:
            return
        topics = [schemas.ROBOT_OBS, schemas.SCENE_OBS, schemas.ACTION, schemas.SIM_STATE]
        if images:
            topics += [schemas.STATIC_IMAGE, schemas.GRIPPER_IMAGE]
        try:
            yield from self._frames(topics, start, stop)
        except (IndexError, RecordingError):
            raise
        except Exception as exc:  # noqa: BLE001 - a corrupt chunk: say so instead of a decoder traceback
            raise RecordingError(
                f"{self.path.name} is damaged near frame {start} ({type(exc).__name__}); run "
                f"`hulc2-app recover {self.path}` to keep every complete second of it"
            ) from exc

    def _frames(self, topics: list[str], start: int, stop: int) -> Iterator[dict]:
        current: dict | None = None
        for _, channel, message in self._reader.iter_messages(
            topics=topics,
            starting_at=frame_time_ns(self.start_ns, start, self.control_hz),
            ending_before=frame_time_ns(self.start_ns, stop, self.control_hz),
        ):
            frame = self._frame_of(message.log_time)
            if current is None or current["frame"] != frame:
                if current is not None:
                    yield current
                current = {"frame": frame}
            _decode_into(current, channel.topic, message.data)
        if current is not None:
            yield current

    def frame(self, index: int, images: bool = True) -> dict:
        """One frame by index (0-based)."""
        if not 0 <= index < len(self):
            raise IndexError(f"frame {index} is outside this recording's 0..{len(self) - 1}")
        return next(self.iter_frames(index, index + 1, images))

    def events(self) -> list[dict]:
        return [json.loads(m.data) for _, _, m in self._reader.iter_messages(topics=[schemas.EVENTS])]

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> Recording:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _decode_into(frame: dict, topic: str, data: bytes) -> None:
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
