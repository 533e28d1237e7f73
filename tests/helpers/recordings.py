"""Recordings damaged or made elsewhere, for the tests of what the app does with them."""

from pathlib import Path
from unittest import mock

import numpy as np
from mcap.writer import Writer

from hulc2_app.record import schemas
from hulc2_app.record.recorder import Recorder


def chunk_offsets(data: bytes) -> list[int]:
    """Where each MCAP chunk record starts in a file's bytes."""
    offsets, pos = [], 8
    while pos < len(data) and data[pos] != 0x0F:
        if data[pos] == 0x06:
            offsets.append(pos)
        pos += 9 + int.from_bytes(data[pos + 1:pos + 9], "little")
    return offsets


def flipped(finished: Path, folder: Path, chunk: int, name: str = "flipped") -> Path:
    """32 bytes flipped in the middle of one chunk's compressed data."""
    data = bytearray(finished.read_bytes())
    offsets = chunk_offsets(bytes(data))
    middle = (offsets[chunk] + offsets[chunk + 1]) // 2
    data[middle:middle + 32] = bytes(b ^ 0xFF for b in data[middle:middle + 32])
    path = folder / f"{name}{schemas.FINAL_SUFFIX}"
    path.write_bytes(bytes(data))
    return path


def crafted_recording(folder: Path, name: str, env, frames: int = 3, events: tuple[bytes, ...] = (),
                      drop: tuple[str, ...] = (), **metadata: str) -> Path:
    """A recording written by the app's recorder as a file edited or made elsewhere could be: `metadata` put over
    the hulc2_app metadata the recorder writes, `events` as raw /events messages, no messages on the `drop` topics."""
    add_metadata, add = Writer.add_metadata, Recorder._add

    def edited_metadata(writer, key: str, data: dict) -> None:
        add_metadata(writer, key, {**data, **metadata} if key == schemas.METADATA_NAME else data)

    def kept(recorder, topic: str, log_time: int, data: bytes) -> None:
        if topic not in drop:
            add(recorder, topic, log_time, data)

    obs = {**env.reset(), "rgb_static": np.zeros((200, 200, 3), np.uint8), "rgb_gripper": np.zeros((84, 84, 3), np.uint8)}
    with mock.patch.object(Writer, "add_metadata", edited_metadata), mock.patch.object(Recorder, "_add", kept):
        recorder = Recorder(folder, source="scripted", scene_hash=env.scene_hash, control_hz=15.0,
                            calibrations=env.camera_calibrations(), name=name)
        for _ in range(frames):
            recorder.write(obs, np.zeros(7), np.zeros(7), env.camera_calibrations(), env.tcp_pose())
        for data in events:
            add(recorder, schemas.EVENTS, recorder.start_ns, data)
        return recorder.close()
