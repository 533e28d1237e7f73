"""Recovering unfinished or damaged recordings: keep every readable chunk, never lose the original.

A recording left with the in-progress suffix (crash, SIGKILL, power loss) or with damaged bytes is
read record by record (`salvage.walk`), stepping over unreadable stretches, and everything readable
is written to a new file. The swap is ordered so that a crash at any moment leaves the recording
recoverable: the original is first hard-linked into originals/ (never over an existing file there),
then the finished, fsync'ed new file replaces it in one rename. A `.recovering` file found later
means the rename never happened; `finish_interrupted` rolls it back.

A file that a live recorder holds locked (`recorder.try_lock`) is left alone: only its writer may
finish it.
"""

from __future__ import annotations

import functools
import io
import json
import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path

from mcap.writer import CompressionType, Writer

from hulc2_app import __version__
from hulc2_app.record import schemas
from hulc2_app.record.recorder import RecordConfig, RecordingError, frame_at, register_channels, try_lock
from hulc2_app.record.salvage import MAGIC, Damage, walk_file
from hulc2_app.record.summary import inspect, metadata_problem, path_problem, timing

ORIGINALS = "originals"


@dataclass
class RecoveryResult:
    """What recovering one file did (or why it was left alone)."""

    original: str
    recovered: str | None  # None when nothing was written: not one complete frame, or left alone
    frames: int
    kept_original: str | None  # where the untouched original now is
    problem: str | None  # what was wrong with the file
    lost: list[tuple[int, int]] = field(default_factory=list)  # (first frame, count) lost inside the file
    left_alone: str | None = None  # why the file was not touched

    def describe(self) -> str:
        """One line for the user."""
        name = Path(self.original).name
        if self.left_alone:
            return f"left {name} alone: {self.left_alone}"
        if self.recovered is None:
            return f"{name}: nothing was complete ({self.problem}); the original is in {self.kept_original}"
        lost = "".join(f"; frames {a}-{a + n - 1} unreadable and dropped" for a, n in self.lost)
        return f"recovered {name}: {self.frames} frames kept in {self.recovered}{lost} (original in {self.kept_original})"


def _final_name(path: Path) -> Path:
    name = path.name
    for suffix in (schemas.PART_SUFFIX, schemas.FINAL_SUFFIX):
        if name.endswith(suffix):
            return path.with_name(name[: -len(suffix)] + schemas.FINAL_SUFFIX)
    raise RecordingError(f"{path.name} is not a recording (expected {schemas.FINAL_SUFFIX} or {schemas.PART_SUFFIX})")


def _fsync_dir(folder: Path) -> None:
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _keep_original(path: Path) -> Path:
    """A second name for the original in originals/ (a hard link: no copy, no window without it).

    An existing file there is never replaced: a new name gets a counter. If that folder already holds
    this very file (an interrupted earlier attempt), it is reused.
    """
    folder = path.parent / ORIGINALS
    folder.mkdir(exist_ok=True)
    stem, suffix = path.name.split(".", 1)
    candidate, n = folder / path.name, 1
    while candidate.exists():
        if os.path.samefile(candidate, path):
            return candidate
        candidate, n = folder / f"{stem}.{n}.{suffix}", n + 1
    try:
        os.link(path, candidate)
    except OSError:  # a file system without hard links
        shutil.copy2(path, candidate)
        with open(candidate, "rb") as f:
            os.fsync(f.fileno())
    _fsync_dir(folder)
    return candidate


def recover(path: str | Path, config: RecordConfig = RecordConfig()) -> RecoveryResult:
    """Rewrite the readable part of a damaged or unfinished recording as a valid, finalised one."""
    path = Path(path)
    problem = path_problem(path)
    if problem is not None:
        raise RecordingError(f"{path.name}: {problem}; nothing to recover")
    try:
        source = open(path, "rb")
    except OSError as exc:
        raise RecordingError(f"cannot read {path.name} ({exc.strerror}); check its permissions") from None
    with source:  # the lock lives as long as this handle
        if not try_lock(source):
            raise RecordingError(f"{path.name} is being recorded right now (another process holds it); "
                                 "it is finalised when that recording stops")
        if os.fstat(source.fileno()).st_size == 0:
            raise RecordingError(f"{path.name} is empty (the recorder stopped right after creating it); "
                                 "nothing to recover, so it is left as it is")
        if source.read(len(MAGIC)) != MAGIC:
            raise RecordingError(f"{path.name} is not an MCAP file; nothing to recover")
        unfinished = path.name.endswith(schemas.PART_SUFFIX)  # always rewritten: no need to check it first
        if not unfinished:
            summary = inspect(path, verify=True)
            unusable = metadata_problem(summary.metadata)
            if not summary.damaged and unusable:
                raise RecordingError(f"{path.name} is not damaged, but its {schemas.METADATA_NAME} metadata is unusable "
                                     f"({unusable}); recovery copies metadata as it is, so it cannot fix that")
            if not summary.damaged:
                raise RecordingError(f"{path.name} is complete and valid; nothing to recover")
        target = _final_name(path)
        if target != path and target.exists():
            return _finish_swap(path, target)
        temporary = target.with_name(target.name + schemas.RECOVERING_SUFFIX)
        frames, lost, problem = _rewrite(path, temporary, config)
        kept = _keep_original(path)
        if frames == 0:
            temporary.unlink(missing_ok=True)
            path.unlink()
            return RecoveryResult(str(path), None, 0, str(kept), problem or "no complete frame")
        os.replace(temporary, target)
        if target != path:
            path.unlink()
        _fsync_dir(path.parent)
    return RecoveryResult(str(path), str(target), frames, str(kept), problem, lost)


def _finish_swap(path: Path, target: Path) -> RecoveryResult:
    """A .part beside the .mcap recovered from it: an earlier recovery stopped between its rename and
    removing the .part. Finish it (the original stays in originals/); any other pair is not ours to pick."""
    recovered = inspect(target)
    if recovered.damaged or recovered.metadata.get("recovered_from") != path.name:
        raise RecordingError(f"{target.name} already exists beside {path.name}; move one of them aside and retry")
    kept = _keep_original(path)
    path.unlink()
    return RecoveryResult(str(path), str(target), recovered.frames, str(kept), "an earlier recovery was interrupted")


@functools.lru_cache(maxsize=1)
def _standard_topics() -> dict[int, str]:
    """Channel id -> topic as the recorder registers them (for chunks whose channel records are lost)."""
    return {cid: topic for topic, cid in register_channels(Writer(io.BytesIO())).items()}


def _rewrite(source: Path, destination: Path, config: RecordConfig) -> tuple[int, list[tuple[int, int]], str | None]:
    """Stream the readable records of source into a new finalised file; (frames kept, frames lost, problem).

    Chunks are only ever cut between frames, so every message of a readable chunk belongs to a
    complete frame. Log times are kept as recorded: a lost second stays a gap in time, and the
    recovery metadata lists it so readers number the kept frames without it.
    """
    topics: dict[int, str] = {}
    start_ns, control_hz, unusable = None, None, None
    frames, last, repeating = 0, -1, False
    lost: list[tuple[int, int]] = []
    problems: list[str] = []
    damage: Damage | None = None
    with open(destination, "wb") as out:
        writer = Writer(out, chunk_size=1 << 40, compression=CompressionType.ZSTD)
        writer.start(library=f"hulc2-app {__version__} (recovered)")
        channels = register_channels(writer)
        for item in walk_file(source):
            if isinstance(item, Damage):
                damage = item
                if item.end is None:
                    problems.append(f"{item.reason}: nothing readable after frame {last}")
                continue
            kind = type(item).__name__
            if kind == "Channel":
                topics[item.id] = item.topic
            elif kind == "Metadata" and item.name != schemas.RECOVERY_METADATA:
                data = dict(item.metadata)
                if item.name == schemas.METADATA_NAME:
                    unusable = metadata_problem(data)  # kept as it is, and said: frames are then numbered as they come
                    start_ns, control_hz = timing(data) or (None, None)
                    data.update(recovered="true", recovered_from=source.name)
                writer.add_metadata(item.name, data)
            elif kind == "Message":
                topic = topics.get(item.channel_id) or _standard_topics().get(item.channel_id)
                if topic not in channels:
                    continue  # a topic this version does not record
                frame = frame_at(start_ns, item.log_time, control_hz) if start_ns is not None else last + 1
                repeating = (frame < last) or (repeating and frame == last)
                if repeating:
                    continue  # a frame already kept, met again (bytes of the file repeated inside it)
                if topic == schemas.ROBOT_OBS:
                    if frame > last + 1:
                        lost.append((last + 1, frame - last - 1))
                        reason = damage.reason if damage is not None else "missing"
                        problems.append(f"frames {last + 1}-{frame - 1}: {reason}")
                    damage, last = None, frame
                    if frames and frames % config.frames_per_chunk == 0:
                        writer.flush()
                    frames += 1
                writer.add_message(channels[topic], item.log_time, item.data, item.publish_time, item.sequence)
        if unusable:
            problems.append(f"its {schemas.METADATA_NAME} metadata is unusable ({unusable}): the app cannot open the "
                            "recovered file (Foxglove can)")
        elif start_ns is None:
            problems.append(f"its {schemas.METADATA_NAME} metadata was unreadable: the app cannot open the "
                            "recovered file (Foxglove can)")
        problem = "; ".join(problems) or ("never finalised" if source.name.endswith(schemas.PART_SUFFIX) else None)
        writer.add_metadata(schemas.RECOVERY_METADATA, {"frames": str(frames), "problem": problem or "",
                                                        "lost": json.dumps(lost)})
        writer.finish()
        out.flush()
        os.fsync(out.fileno())
    return frames, lost, problem


def unfinished(directory: str | Path) -> list[Path]:
    """Recordings in a folder that were never finalised."""
    return sorted(Path(directory).glob(f"*{schemas.PART_SUFFIX}"))


def finish_interrupted(directory: str | Path) -> list[RecoveryResult]:
    """Roll back recoveries a crash interrupted (a `.recovering` file left behind).

    The new file replaces the recording only by one rename, so a `.recovering` one was never swapped in:
    it is deleted and the recording can be recovered again. If its original is not in the folder any more
    (an older version moved it away first), it is put back from originals/. What cannot be rolled back
    is returned, left alone.
    """
    directory = Path(directory)
    left = []
    for leftover in sorted(directory.glob(f"*{schemas.FINAL_SUFFIX}{schemas.RECOVERING_SUFFIX}")):
        stem = leftover.name[: -len(schemas.FINAL_SUFFIX + schemas.RECOVERING_SUFFIX)]
        originals = [directory / f"{stem}{suffix}" for suffix in (schemas.PART_SUFFIX, schemas.FINAL_SUFFIX)]
        if not any(p.exists() for p in originals):
            kept = [directory / ORIGINALS / p.name for p in originals if (directory / ORIGINALS / p.name).is_file()]
            if not kept:
                reason = "an interrupted recovery whose original is gone; check it and rename it to .mcap if it is good"
                left.append(RecoveryResult(str(leftover), None, 0, None, reason, left_alone=reason))
                continue
            os.link(kept[0], directory / kept[0].name)
        leftover.unlink()
    return left


def recover_all(directory: str | Path) -> list[RecoveryResult]:
    """Recover every unfinished recording in the folder (what start-up does), one file at a time: a file
    that cannot be recovered is left alone with its reason and the rest go on."""
    results = finish_interrupted(directory)
    for path in unfinished(directory):
        try:
            results.append(recover(path))
        except (RecordingError, OSError) as exc:
            results.append(RecoveryResult(str(path), None, 0, None, str(exc), left_alone=str(exc)))
    return results
