"""The dataset cache: a recording decoded once into numpy memmaps at the models' image sizes.

Training never decodes MCAP or JPEG per batch. The cache of a recordings folder lives in
`<recordings>/.cache/`, one folder per recording and settings:

    <stem>-<recording key>-<settings key>/
        rgb_static.npy, rgb_gripper.npy   uint8, (frames, size, size, 3) at the settings' sizes
        rel.npy, abs.npy                   float32, (frames, 7): the action taken from each frame
        robot_obs.npy, scene_obs.npy       float32, (frames, 15) and (frames, 26)
        meta.json                          recording id, frames, key, source file, settings, version
        features/                          per-frame encoder outputs (features.py)

The recording key hashes the file's identity (recording id, size, modification time), the settings
key the settings and CACHE_VERSION. Several consumers (the affordance model at 128 px, a policy at
another size) each keep their own folder; a build removes only the folders of the same file name
with another recording key (the file changed), and `prune_caches` those of recordings that are gone
or changed and leftovers of crashed builds. A folder is built as `<name>.building`, locked while it
is built, and renamed into place, so an interrupted build never leaves a half cache and a pruner can
tell a crashed build from one in progress.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from PIL import Image

from hulc2_app.config import DATA
from hulc2_app.errors import Hulc2Error
from hulc2_app.record.reader import Recording
from hulc2_app.record.recorder import RecordingError, try_lock
from hulc2_app.record.schemas import FINAL_SUFFIX
from hulc2_app.record.summary import inspect

CACHE_VERSION = 2  # 2: folders named <stem>-<recording key>-<settings key>, kept per settings
MIN_SIZE, MAX_SIZE = 8, 512  # pixels; the models train at 32..512 (`train affordance --size`)
BUILDING = ".building"
KEY_LENGTH = 12  # hex digits of each key in a folder name
_FOLDER = re.compile(rf"(?P<stem>.+)-(?P<recording>[0-9a-f]{{{KEY_LENGTH}}})-[0-9a-f]{{{KEY_LENGTH}}}"
                     rf"(?P<building>{re.escape(BUILDING)})?")


class CacheError(Hulc2Error, RuntimeError):
    """A cache or feature array that cannot be built or read; the message says why and what to do."""


@dataclass(frozen=True)
class CacheConfig:
    """Image sizes the models want (square); the static camera is 200 px, the gripper camera 84 px."""

    static_size: int = DATA.cache_static_size
    gripper_size: int = DATA.cache_gripper_size

    def __post_init__(self) -> None:
        for name in ("static_size", "gripper_size"):
            size = getattr(self, name)
            if not isinstance(size, int) or not MIN_SIZE <= size <= MAX_SIZE:
                raise ValueError(f"the {name.replace('_', ' ')} must be a whole number of pixels in "
                                 f"{MIN_SIZE}..{MAX_SIZE}, not {size!r}")


ARRAYS = ("rgb_static", "rgb_gripper", "rel", "abs", "robot_obs", "scene_obs")


def _digest(value: dict) -> str:
    return hashlib.sha1(json.dumps(value, sort_keys=True).encode()).hexdigest()[:KEY_LENGTH]


def recording_key(path: str | Path) -> str:
    """The identity of a recording file as it is now (id, size, modification time): it changes when the
    file is rewritten (recovered, replaced), which makes its caches stale."""
    summary = inspect(path)
    if summary.damaged:
        raise RecordingError(f"{Path(path).name} is damaged ({summary.problem}); recover it before caching")
    stat = Path(path).stat()
    return _digest({"id": summary.recording_id, "size": stat.st_size, "mtime_ns": stat.st_mtime_ns})


def settings_key(config: CacheConfig) -> str:
    """The settings a cache was built with, and the cache format."""
    return _digest({"config": asdict(config), "version": CACHE_VERSION})


def resize_image(rgb: np.ndarray, size: int) -> np.ndarray:
    """A square image at size x size (Pillow bilinear, antialiased when shrinking): how the cache stores
    frames, so every consumer of a live frame resizes it the same way."""
    if rgb.shape[0] == size and rgb.shape[1] == size:
        return rgb
    return np.asarray(Image.fromarray(rgb).resize((size, size), Image.BILINEAR))


class CachedRecording:
    """Memory-mapped arrays of one recording: (frames, ...) per name in ARRAYS."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self.meta = json.loads((folder / "meta.json").read_text())
        self.frames = int(self.meta["frames"])
        self.arrays = {name: np.load(folder / f"{name}.npy", mmap_mode="r") for name in ARRAYS}

    def __getitem__(self, name: str) -> np.ndarray:
        return self.arrays[name]

    def windows(self, starts: np.ndarray, length: int, names: tuple[str, ...] = ARRAYS) -> dict[str, np.ndarray]:
        """Batches of consecutive frames: (len(starts), length, ...) per array."""
        index = np.asarray(starts)[:, None] + np.arange(length)[None, :]
        if index.min() < 0 or index.max() >= self.frames:
            raise IndexError(f"windows reach outside frames 0..{self.frames - 1}")
        return {name: self.arrays[name][index] for name in names}

    def sample_windows(self, rng: np.random.Generator, batch: int, length: int,
                       names: tuple[str, ...] = ARRAYS) -> dict[str, np.ndarray]:
        return self.windows(rng.integers(0, self.frames - length + 1, size=batch), length, names)


def build_cache(path: str | Path, root: str | Path, config: CacheConfig = CacheConfig()) -> CachedRecording:
    """The recording's cache at these settings under root, built now if missing; caches of an earlier
    version of the file go, those of other settings stay (other consumers use them)."""
    path, root = Path(path), Path(root)
    recording, settings = recording_key(path), settings_key(config)
    folder = root / f"{path.stem}-{recording}-{settings}"
    if (folder / "meta.json").is_file():
        return CachedRecording(folder)
    build_folder(folder, lambda temporary: _decode_into(temporary, path, f"{recording}-{settings}", config))
    for old in root.iterdir():
        match = _FOLDER.fullmatch(old.name)
        if match and match["stem"] == path.stem and match["recording"] != recording:
            _remove_unless_building(old)
    return CachedRecording(folder)


def build_folder(folder: Path, fill: Callable[[Path], None]) -> None:
    """Build folder atomically: fill(temporary) writes it as `<folder>.building`, locked meanwhile, and it
    is renamed into place (replacing an older folder of that name); a failure leaves neither behind."""
    temporary = folder.with_name(folder.name + BUILDING)
    temporary.parent.mkdir(parents=True, exist_ok=True)
    if temporary.exists():
        _remove_unless_building(temporary)  # a crashed build's leftover
    busy = CacheError(f"{folder} is being built by another process; try again when it has finished")
    try:
        temporary.mkdir()
    except FileExistsError:
        raise busy from None
    lock = _try_lock(temporary)
    if lock is None:
        raise busy
    try:
        fill(temporary)
        if folder.exists():  # another format version's: never read again
            shutil.rmtree(folder)
        os.replace(temporary, folder)
    except BaseException:  # a bad frame, a full disk, Ctrl+C
        shutil.rmtree(temporary, ignore_errors=True)
        raise
    finally:
        os.close(lock)


def _try_lock(folder: Path) -> int | None:
    """A descriptor holding folder's exclusive lock, or None if another process holds it (a build in
    progress) or the folder is gone. The kernel drops the lock when its holder dies, SIGKILL included."""
    try:
        fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY)
    except FileNotFoundError:
        return None
    if not try_lock(fd):
        os.close(fd)
        return None
    return fd


def _remove_unless_building(folder: Path) -> None:
    """Remove folder unless a build in progress holds it (then it stays)."""
    lock = _try_lock(folder)
    if lock is None:
        return
    try:
        shutil.rmtree(folder)
    finally:
        os.close(lock)


def _size(folder: Path) -> int:
    """Bytes of the files under folder."""
    return sum(os.lstat(os.path.join(top, name)).st_size for top, _, names in os.walk(folder) for name in names)


@dataclass
class PruneReport:
    """What a prune removed (or would remove, on a dry run) and what it left alone, with the reasons."""

    dry_run: bool
    removed: list[dict] = field(default_factory=list)  # {"folder", "why", "bytes"}
    left_alone: list[dict] = field(default_factory=list)  # {"folder", "why"}

    @property
    def freed_bytes(self) -> int:
        return sum(entry["bytes"] for entry in self.removed)

    def describe(self) -> list[str]:
        """One line per folder, for people."""
        verb = "would remove" if self.dry_run else "removed"
        return ([f"{verb} {e['folder']} ({e['why']}, {e['bytes'] / 1e6:.1f} MB)" for e in self.removed]
                + [f"left {e['folder']} alone ({e['why']})" for e in self.left_alone])

    def to_dict(self) -> dict:
        return {"dry_run": self.dry_run, "removed": self.removed, "freed_bytes": self.freed_bytes,
                "left_alone": self.left_alone}


def prune_caches(recordings: str | Path, root: str | Path, dry_run: bool = False) -> PruneReport:
    """Remove the caches under root (with their feature arrays) whose recording in the recordings folder
    is gone or changed, those of older cache versions, and leftovers of crashed builds; caches of other
    settings, builds in progress and folders that are not caches stay."""
    recordings, root = Path(recordings), Path(root)
    report = PruneReport(dry_run)
    now: dict[str, str | None] = {}  # stem -> the key of its recording as it is now; None: gone
    unreadable: dict[str, str] = {}  # stem -> why its recording's key cannot be told (a damaged file)

    def why_stale(folder: Path) -> str | None:
        if folder.name.endswith(BUILDING):
            return "left by a build that did not finish"
        match = _FOLDER.fullmatch(folder.name)
        if match is None:
            return "built by an older version of the app" if _older_version(folder) else None
        stem = match["stem"]
        if stem not in now and stem not in unreadable:
            path = recordings / f"{stem}{FINAL_SUFFIX}"
            try:
                now[stem] = recording_key(path) if path.is_file() else None
            except RecordingError as exc:  # recovery may give the file back: keep its caches until then
                unreadable[stem] = str(exc)
        if stem in unreadable:
            report.left_alone.append({"folder": str(folder), "why": unreadable[stem]})
            return None
        if now[stem] is None:
            return "its recording is gone"
        return "its recording changed" if now[stem] != match["recording"] else None

    for folder in sorted(root.iterdir()) if root.is_dir() else []:
        if folder.is_symlink() or not folder.is_dir():
            continue
        why = why_stale(folder)
        if why is None:
            continue
        lock = _try_lock(folder)
        if lock is None:
            if folder.exists():
                report.left_alone.append({"folder": str(folder), "why": "being built by another process"})
            continue
        try:
            size = _size(folder)
            if not dry_run:
                shutil.rmtree(folder)
        finally:
            os.close(lock)
        report.removed.append({"folder": str(folder), "why": why, "bytes": size})
    return report


def _older_version(folder: Path) -> bool:
    """Whether folder is a cache that another CACHE_VERSION built (the app never reads it again)."""
    try:
        meta = json.loads((folder / "meta.json").read_text())
    except (OSError, ValueError):
        return False
    return isinstance(meta, dict) and "version" in meta and meta["version"] != CACHE_VERSION


def _decode_into(temporary: Path, path: Path, key: str, config: CacheConfig) -> None:
    """Every frame of the recording, resized, into the arrays and meta.json of the folder being built."""
    with Recording(path) as recording:
        n = len(recording)
        shapes = {
            "rgb_static": ((n, config.static_size, config.static_size, 3), np.uint8),
            "rgb_gripper": ((n, config.gripper_size, config.gripper_size, 3), np.uint8),
            "rel": ((n, 7), np.float32), "abs": ((n, 7), np.float32),
            "robot_obs": ((n, 15), np.float32), "scene_obs": ((n, 26), np.float32),
        }
        arrays = {name: np.lib.format.open_memmap(temporary / f"{name}.npy", mode="w+", dtype=dtype, shape=shape)
                  for name, (shape, dtype) in shapes.items()}
        for frame in recording.iter_frames():
            k = frame["frame"]
            arrays["rgb_static"][k] = resize_image(frame["rgb_static"], config.static_size)
            arrays["rgb_gripper"][k] = resize_image(frame["rgb_gripper"], config.gripper_size)
            for name in ("rel", "abs", "robot_obs", "scene_obs"):
                arrays[name][k] = frame[name]
        for array in arrays.values():
            array.flush()
        del arrays
        meta = {"recording_id": recording.recording_id, "frames": n, "key": key, "source": str(path),
                "config": asdict(config), "version": CACHE_VERSION}
    (temporary / "meta.json").write_text(json.dumps(meta, indent=2))
