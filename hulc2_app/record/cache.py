"""The dataset cache: a recording decoded once into numpy memmaps at the models' image sizes.

Training never decodes MCAP or JPEG per batch. A cache folder is keyed by the recording's identity
(id, size, modification time) and the settings, so it is rebuilt when either changes; it is built in
a temporary folder and renamed into place, so an interrupted build never leaves a half cache.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from PIL import Image

from hulc2_app.record.reader import Recording, inspect
from hulc2_app.record.recorder import RecordingError

CACHE_VERSION = 1
MIN_SIZE, MAX_SIZE = 8, 512  # pixels; the models train at 32..512 (`train affordance --size`)


@dataclass(frozen=True)
class CacheConfig:
    """Image sizes the models want (square); the static camera is 200 px, the gripper camera 84 px."""

    static_size: int = 128
    gripper_size: int = 84

    def __post_init__(self) -> None:
        for name in ("static_size", "gripper_size"):
            size = getattr(self, name)
            if not isinstance(size, int) or not MIN_SIZE <= size <= MAX_SIZE:
                raise ValueError(f"the {name.replace('_', ' ')} must be a whole number of pixels in "
                                 f"{MIN_SIZE}..{MAX_SIZE}, not {size!r}")


ARRAYS = ("rgb_static", "rgb_gripper", "rel", "abs", "robot_obs", "scene_obs")


def cache_key(path: str | Path, config: CacheConfig) -> str:
    summary = inspect(path)
    if summary.damaged:
        raise RecordingError(f"{Path(path).name} is damaged ({summary.problem}); recover it before caching")
    stat = Path(path).stat()
    identity = {"id": summary.recording_id, "size": stat.st_size, "mtime_ns": stat.st_mtime_ns,
                "config": asdict(config), "version": CACHE_VERSION}
    return hashlib.sha1(json.dumps(identity, sort_keys=True).encode()).hexdigest()[:16]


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
    """The recording's cache under root, built now if missing or stale."""
    path = Path(path)
    key = cache_key(path, config)
    folder = Path(root) / f"{path.stem}-{key}"
    if (folder / "meta.json").is_file():
        return CachedRecording(folder)
    temporary = folder.with_name(folder.name + ".building")
    shutil.rmtree(temporary, ignore_errors=True)
    temporary.mkdir(parents=True)
    try:
        _decode_into(temporary, path, key, config)
        stale = [p for p in Path(root).glob(f"{path.stem}-*") if p.is_dir() and p != temporary]
        os.replace(temporary, folder)
    finally:  # a failed build (a bad frame, a full disk, Ctrl+C) leaves no half cache behind
        shutil.rmtree(temporary, ignore_errors=True)
    for old in stale:  # earlier settings or an older version of the file
        shutil.rmtree(old, ignore_errors=True)
    return CachedRecording(folder)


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
