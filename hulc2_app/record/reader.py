"""Reading recordings: frames by index or in order, and the events, from a file record/summary.py has
checked.

Every chunk is read through salvage's checks (bounded decompression, CRC) before anything in it is decoded.
"""


from __future__ import annotations

import base64
import heapq
import io
import json
import os
from collections.abc import Iterator
from pathlib import Path

import numpy as np
from mcap.records import Message
from PIL import Image

from hulc2_app.record import schemas
from hulc2_app.record.recorder import RecordingError, frame_at, frame_time_ns
from hulc2_app.record.salvage import Unreadable, chunk_records, read_chunk
from hulc2_app.record.summary import file_problem, inspect, metadata_problem, read_index, timing, unusable_text
from hulc2_app.sim.observation import Frame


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
        problem, _ = file_problem(self.path)
        if problem is not None:  # nothing recovery could work on
            raise RecordingError(f"{name} cannot be opened: {problem}")
        summary = inspect(self.path)
        if summary.damaged:
            raise RecordingError(f"{name} is damaged ({summary.problem}); run `hulc2-app recover {self.path}` "
                                 "to keep every complete second of it")
        unusable = metadata_problem(summary.metadata)
        if unusable:  # the file is as it was written: recovery copies metadata as it is, so it is no advice here
            raise RecordingError(f"{name} cannot be opened: {unusable_text(unusable)}; its data is intact (Foxglove can "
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
            index = read_index(self._file, self._size)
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
