"""The MCAP recorder: writes a session as it is recorded, one chunk about every second.

Nothing is buffered beyond the chunk in progress: every `frames_per_chunk` frames the chunk is
compressed, written and fsync'ed, so a crash loses at most about one second. The file carries the
in-progress suffix until close() writes the summary and renames it.
"""

from __future__ import annotations

import base64
import fcntl
import io
import json
import os
import time
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import IO

import numpy as np
from mcap.writer import CompressionType, Writer
from PIL import Image

from hulc2_app import __version__
from hulc2_app.errors import Hulc2Error
from hulc2_app.record import schemas
from hulc2_app.sim.cameras import CameraCalibration
from hulc2_app.sim.env import ROBOT_OBS_NAMES, SCENE_OBS_NAMES, STATE_SPEC
from hulc2_app.sim.observation import Observation
from hulc2_app.sim.rotations import mat_to_quat

SOURCES = ("teleop", "scripted", "agent")


@dataclass(frozen=True)
class RecordConfig:
    """How recordings are written."""

    jpeg_quality: int = 50  # with optimised Huffman tables: ~4 + 1.5 kB per frame, under 5 MB/min
    frames_per_chunk: int = 15  # one second at 15 Hz: what a crash can lose
    fsync: bool = True  # make each finished chunk durable, not just handed to the OS


class RecordingError(Hulc2Error, RuntimeError):
    """A recording could not be written or read; the message says what to do."""


def frame_time_ns(start_ns: int, frame: int, control_hz: float) -> int:
    """Log time of a frame: exact multiples of the control period from the start."""
    return start_ns + int(round(frame * 1e9 / control_hz))


def frame_at(start_ns: int, log_time: int, control_hz: float) -> int:
    """The frame a log time belongs to (the inverse of frame_time_ns)."""
    return int(round((log_time - start_ns) * control_hz / 1e9))


def try_lock(file: IO[bytes] | int) -> bool:
    """Take the exclusive lock that marks a recording as being written; False if someone holds it.

    The recorder holds it until the file is finalised, so recovery (at start-up, `recover`, a second
    app on the same folder) can tell a live recording from one a crash left behind. The kernel drops
    the lock when the writer dies, SIGKILL included.
    """
    try:
        fcntl.flock(file, fcntl.LOCK_EX | fcntl.LOCK_NB)  # a file object or a descriptor
    except BlockingIOError:
        return False
    return True


def register_channels(writer: Writer) -> dict[str, int]:
    """Register every topic's schema and channel with a writer; topic -> channel id.

    The ids depend only on this registration order, so recovery can name the channels of chunks
    whose channel records were lost.
    """
    channels = {}
    schema_ids: dict[str, int] = {}
    for topic, cls in schemas.PROTOBUF_TOPICS.items():
        name = cls.DESCRIPTOR.full_name
        if name not in schema_ids:
            schema_ids[name] = writer.register_schema(name, "protobuf", schemas.file_descriptor_set(cls))
        channels[topic] = writer.register_channel(topic, "protobuf", schema_ids[name])
    metadata = {schemas.ROBOT_OBS: {"names": ",".join(ROBOT_OBS_NAMES)},
                schemas.SCENE_OBS: {"names": ",".join(SCENE_OBS_NAMES)}}
    for topic, (name, _) in schemas.JSON_SCHEMAS.items():
        schema_id = writer.register_schema(name, "jsonschema", schemas.json_schema_bytes(topic))
        channels[topic] = writer.register_channel(topic, "json", schema_id, metadata.get(topic, {}))
    return channels


def encode_jpeg(rgb: np.ndarray, quality: int) -> bytes:
    out = io.BytesIO()
    Image.fromarray(rgb).save(out, "JPEG", quality=quality, optimize=True)
    return out.getvalue()


def new_recording_name(source: str) -> str:
    """A sortable, unique file stem: UTC time, source and a short random id."""
    return f"{time.strftime('%Y%m%d-%H%M%S', time.gmtime())}-{source}-{uuid.uuid4().hex[:6]}"


def _timestamp(ns: int):
    from google.protobuf.timestamp_pb2 import Timestamp

    return Timestamp(seconds=ns // 1_000_000_000, nanos=ns % 1_000_000_000)


def _optical_pose(cal: CameraCalibration) -> tuple[np.ndarray, np.ndarray]:
    """Camera pose in the optical convention Foxglove expects (OpenGL's y and z flipped)."""
    rot = cal.cam_to_world[:3, :3] @ np.diag([1.0, -1.0, -1.0])
    return cal.cam_to_world[:3, 3], rot


class Recorder:
    """Writes frames of one session to recordings/<name>.mcap.part, then finalises it."""

    def __init__(self, directory: str | Path, *, source: str, scene_hash: str, control_hz: float,
                 calibrations: dict[str, CameraCalibration], seed: int | None = None,
                 name: str | None = None, config: RecordConfig = RecordConfig()) -> None:
        if source not in SOURCES:
            raise RecordingError(f"source must be one of {SOURCES}, got {source!r}")
        self.config = config
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.name = name or new_recording_name(source)
        self.recording_id = self.name
        self.path = self.directory / f"{self.name}{schemas.PART_SUFFIX}"
        self.final_path = self.directory / f"{self.name}{schemas.FINAL_SUFFIX}"
        if self.path.exists() or self.final_path.exists():
            raise RecordingError(f"a recording named {self.name} already exists in {self.directory}")
        self.source = source
        self.control_hz = control_hz
        self.frames = 0
        self.start_ns = time.time_ns()
        self._last_gripper: float | None = None
        self._file = open(self.path, "wb")
        try_lock(self._file)  # a file created a moment ago: nobody else can hold it yet
        self._first_write: float | None = None
        self._writer = Writer(self._file, chunk_size=1 << 40, compression=CompressionType.ZSTD)
        self._writer.start(profile="", library=f"hulc2-app {__version__}")
        self._channels = register_channels(self._writer)
        self._writer.add_metadata(schemas.METADATA_NAME, {
            "recording_id": self.recording_id,
            "format_version": schemas.FORMAT_VERSION,
            "app_version": __version__,
            "scene_hash": scene_hash,
            "control_hz": repr(control_hz),
            "source": source,
            "seed": "" if seed is None else str(seed),
            "start_ns": str(self.start_ns),
            "state_spec": str(int(STATE_SPEC)),
            "cameras": json.dumps({k: c.to_dict() for k, c in calibrations.items()}),
            "robot_obs_names": ",".join(ROBOT_OBS_NAMES),
            "scene_obs_names": ",".join(SCENE_OBS_NAMES),
        })
        self._sync()
        self._closed = False

    # ---------------------------------------------------------------- writing
    def _add(self, topic: str, log_time: int, data: bytes) -> None:
        self._writer.add_message(self._channels[topic], log_time=log_time, data=data, publish_time=log_time)

    def _json(self, topic: str, log_time: int, message: dict) -> None:
        self._add(topic, log_time, json.dumps(message, separators=(",", ":")).encode())

    def write(self, obs: Observation, rel: np.ndarray, abs_: np.ndarray, calibrations: dict[str, CameraCalibration],
              tcp: tuple[np.ndarray, np.ndarray]) -> int:
        """Record one frame: the observation, the action taken from it, and the cameras' and TCP's poses.

        calibrations are keyed 'static' and 'gripper' (PlayTableEnv.camera_calibrations()).
        """
        if self._closed:
            raise RecordingError("this recording is closed; start a new one")
        frame = self.frames
        if self._first_write is None:
            self._first_write = time.perf_counter()
        t = frame_time_ns(self.start_ns, frame, self.control_hz)
        stamp = _timestamp(t)
        quality = self.config.jpeg_quality
        for key, topic in (("static", schemas.STATIC_IMAGE), ("gripper", schemas.GRIPPER_IMAGE)):
            image = schemas.CompressedImage(timestamp=stamp, frame_id=schemas.CAMERA_FRAMES[key], format="jpeg",
                                            data=encode_jpeg(obs[f"rgb_{key}"], quality))
            self._add(topic, t, image.SerializeToString())
        if frame % self.config.frames_per_chunk == 0:  # every chunk can be shown on its own
            self._write_calibrations(t, stamp, calibrations)
        self._write_transforms(t, stamp, calibrations, tcp)
        self._json(schemas.ROBOT_OBS, t, {"frame": frame, "values": obs["robot_obs"].tolist()})
        self._json(schemas.SCENE_OBS, t, {"frame": frame, "values": obs["scene_obs"].tolist()})
        self._json(schemas.ACTION, t, {"frame": frame, "rel": np.asarray(rel).tolist(),
                                       "abs": np.asarray(abs_).tolist(), "source": self.source})
        self._json(schemas.SIM_STATE, t, {"frame": frame, "spec": int(STATE_SPEC),
                                          "state": base64.b64encode(np.asarray(obs["state"], np.float64).tobytes()).decode()})
        gripper = float(rel[6])
        if self._last_gripper is not None and gripper != self._last_gripper:
            self.event("gripper_open" if gripper > 0 else "gripper_close")
        self._last_gripper = gripper
        self.frames += 1
        if self.frames % self.config.frames_per_chunk == 0:
            self._sync()
        return frame

    def event(self, kind: str, **fields) -> None:
        """An event at the current frame (gripper_open/close, or a task with start/end/success)."""
        frame = max(self.frames - 1, 0) if kind == "task" else self.frames
        t = frame_time_ns(self.start_ns, frame, self.control_hz)
        self._json(schemas.EVENTS, t, {"frame": frame, "kind": kind, **fields})

    def _write_calibrations(self, t: int, stamp, calibrations: dict[str, CameraCalibration]) -> None:
        for key, topic in (("static", schemas.STATIC_CALIBRATION), ("gripper", schemas.GRIPPER_CALIBRATION)):
            cal = calibrations[key]
            k = cal.intrinsics
            msg = schemas.CameraCalibration(
                timestamp=stamp, frame_id=schemas.CAMERA_FRAMES[key], width=cal.width, height=cal.height,
                distortion_model="plumb_bob", D=[0.0] * 5, K=k.reshape(-1).tolist(),
                R=np.eye(3).reshape(-1).tolist(),
                P=np.hstack([k, np.zeros((3, 1))]).reshape(-1).tolist(),
            )
            self._add(topic, t, msg.SerializeToString())

    def _write_transforms(self, t: int, stamp, calibrations: dict[str, CameraCalibration],
                          tcp: tuple[np.ndarray, np.ndarray]) -> None:
        msg = schemas.FrameTransforms()
        poses = [(schemas.TCP_FRAME, tcp[0], tcp[1])]
        for key, cal in calibrations.items():
            pos, rot = _optical_pose(cal)
            poses.append((schemas.CAMERA_FRAMES[key], pos, rot))
        for child, pos, rot in poses:
            w, x, y, z = mat_to_quat(rot)
            tf = msg.transforms.add()
            tf.timestamp.CopyFrom(stamp)
            tf.parent_frame_id = schemas.WORLD_FRAME
            tf.child_frame_id = child
            tf.translation.x, tf.translation.y, tf.translation.z = (float(v) for v in pos)
            tf.rotation.x, tf.rotation.y, tf.rotation.z, tf.rotation.w = float(x), float(y), float(z), float(w)
        self._add(schemas.TF, t, msg.SerializeToString())

    def _sync(self) -> None:
        self._writer.flush()
        if self.config.fsync:
            os.fsync(self._file.fileno())

    # ---------------------------------------------------------------- finishing
    @property
    def bytes_written(self) -> int:
        return self._file.tell()

    @property
    def duration_s(self) -> float:
        return self.frames / self.control_hz

    @property
    def real_rate_hz(self) -> float | None:
        """Frames per wall-clock second so far: under the control rate when the machine cannot keep up,
        so a minute of recording then holds less than a minute of frames."""
        if self._first_write is None or self.frames < 2:
            return None
        elapsed = time.perf_counter() - self._first_write
        return (self.frames - 1) / elapsed if elapsed > 0 else None

    def close(self) -> Path:
        """Write the summary, make the file durable and give it its final name."""
        if self._closed:
            return self.final_path
        self._closed = True
        rate = self.real_rate_hz
        if rate is not None:
            self._writer.add_metadata(schemas.TIMING_METADATA, {"real_rate_hz": f"{rate:.3f}",
                                                               "frames": str(self.frames)})
        self._writer.finish()
        self._file.flush()
        os.fsync(self._file.fileno())
        self._file.close()
        os.replace(self.path, self.final_path)
        return self.final_path

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
