"""Recovering unfinished recordings: keep every complete chunk, never lose the original.

A recording left with the in-progress suffix (crash, SIGKILL, power loss) is read record by record
up to the first incomplete or corrupt chunk. What was complete is written to a new file, which
replaces the recording only once it is finished and fsync'ed; the original moves to originals/.
"""

from __future__ import annotations

import os
import shutil
from dataclasses import dataclass
from pathlib import Path

from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from hulc2_app import __version__
from hulc2_app.record import schemas
from hulc2_app.record.reader import MAGIC, inspect
from hulc2_app.record.recorder import RecordConfig, RecordingError

ORIGINALS = "originals"


@dataclass
class RecoveryResult:
    original: str
    recovered: str | None  # None when not one frame was complete
    frames: int
    kept_original: str
    problem: str | None


def _final_name(path: Path) -> Path:
    name = path.name
    for suffix in (schemas.PART_SUFFIX, schemas.FINAL_SUFFIX):
        if name.endswith(suffix):
            return path.with_name(name[: -len(suffix)] + schemas.FINAL_SUFFIX)
    raise RecordingError(f"{path.name} is not a recording (expected {schemas.FINAL_SUFFIX} or {schemas.PART_SUFFIX})")


def recover(path: str | Path, config: RecordConfig = RecordConfig()) -> RecoveryResult:
    """Rewrite the complete part of a damaged or unfinished recording as a valid, finalised one."""
    path = Path(path)
    if not path.is_file():
        raise RecordingError(f"{path} does not exist")
    with open(path, "rb") as f:
        if f.read(len(MAGIC)) != MAGIC:
            raise RecordingError(f"{path.name} is not an MCAP file; nothing to recover")
    summary = inspect(path, verify=True)
    if not summary.damaged and not summary.in_progress:
        raise RecordingError(f"{path.name} is complete and valid; nothing to recover")
    target = _final_name(path)
    temporary = target.with_name(target.name + ".recovering")
    frames, problem = _rewrite(path, temporary, config)
    originals = path.parent / ORIGINALS
    originals.mkdir(exist_ok=True)
    kept = originals / path.name
    shutil.move(str(path), kept)
    if frames == 0:
        temporary.unlink(missing_ok=True)
        return RecoveryResult(str(path), None, 0, str(kept), problem or "no complete frame")
    os.replace(temporary, target)
    return RecoveryResult(str(path), str(target), frames, str(kept), problem)


def _rewrite(source: Path, destination: Path, config: RecordConfig) -> tuple[int, str | None]:
    """Stream the readable records of source into a new finalised file; (frames kept, first error).

    Chunks are only ever cut between frames, so every message read from a complete chunk belongs
    to a complete frame.
    """
    channels: dict[int, object] = {}
    schema_ids: dict[int, int] = {}
    channel_ids: dict[int, int] = {}
    frames = 0
    problem = None
    with open(source, "rb") as f, open(destination, "wb") as out:
        writer = Writer(out, chunk_size=1 << 40, compression=CompressionType.ZSTD)
        writer.start(library=f"hulc2-app {__version__} (recovered)")
        try:
            for record in StreamReader(f, validate_crcs=True).records:
                kind = type(record).__name__
                if kind == "Schema":
                    schema_ids[record.id] = writer.register_schema(record.name, record.encoding, record.data)
                elif kind == "Channel":
                    channels[record.id] = record
                    channel_ids[record.id] = writer.register_channel(
                        record.topic, record.message_encoding, schema_ids.get(record.schema_id, 0), dict(record.metadata))
                elif kind == "Metadata":
                    data = dict(record.metadata)
                    if record.name == schemas.METADATA_NAME:
                        data.update(recovered="true", recovered_from=source.name)
                    writer.add_metadata(record.name, data)
                elif kind == "Message":
                    if channels[record.channel_id].topic == schemas.ROBOT_OBS:
                        if frames and frames % config.frames_per_chunk == 0:
                            writer.flush()
                        frames += 1
                    writer.add_message(channel_ids[record.channel_id], record.log_time, record.data,
                                       record.publish_time, record.sequence)
        except Exception as exc:  # noqa: BLE001 - the first bad byte ends what can be kept
            problem = f"{type(exc).__name__}: {exc}"
        writer.add_metadata(f"{schemas.METADATA_NAME}.recovery", {"frames": str(frames), "problem": problem or ""})
        writer.finish()
        out.flush()
        os.fsync(out.fileno())
    return frames, problem


def unfinished(directory: str | Path) -> list[Path]:
    """Recordings in a folder that were never finalised."""
    return sorted(Path(directory).glob(f"*{schemas.PART_SUFFIX}"))


def recover_all(directory: str | Path) -> list[RecoveryResult]:
    """Recover every unfinished recording in the folder (what start-up does)."""
    return [recover(p) for p in unfinished(directory)]
