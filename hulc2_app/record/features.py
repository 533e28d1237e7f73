"""Per-frame feature arrays: a frozen encoder's output for every frame of a cached recording.

A policy trained on frozen image features reads rows of floats instead of decoding and encoding
images, at hundreds of windows a second. The features of a camera live inside the dataset cache
folder (cache.py) of the recording and settings whose images they encode, so they go when it goes:

    <cache folder>/features/<camera>-<encoder key>/
        features.npy   float16, (frames, D): row k is encode(rgb_<camera>[k])
        meta.json      version (FEATURES_VERSION), encoder key, camera, frames, dim

The encoder key names the encoder checkpoint (`encoder_key` hashes its weights and config files):
an array is reused while its key and FEATURES_VERSION match and rebuilt when the version differs,
never misread; features of other encoders stay beside it. Arrays are built like caches: in a
locked `.building` folder renamed into place when complete.
"""

from __future__ import annotations

import hashlib
import json
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hulc2_app.record.cache import CachedRecording, CacheError, build_folder

FEATURES_VERSION = 1
CAMERAS = ("static", "gripper")
_KEY = re.compile(r"[A-Za-z0-9_-][A-Za-z0-9_.-]{0,63}")  # a file name's part: no separators, no leading dot

Encoder = Callable[[np.ndarray], np.ndarray]  # uint8 (N, H, W, 3) -> (N, D)


@dataclass(frozen=True)
class FeatureArray:
    """One camera's features of a cached recording: `array` is a read-only (frames, D) float16 memmap."""

    folder: Path
    camera: str
    encoder_key: str
    array: np.ndarray

    @property
    def frames(self) -> int:
        return self.array.shape[0]

    @property
    def dim(self) -> int:
        return self.array.shape[1]


def encoder_key(*files: str | Path) -> str:
    """A key for an encoder checkpoint: a hash of its files' contents (its weights and its config), so
    features of retrained or edited weights are never taken for those of the old ones."""
    digest = hashlib.sha256()
    for file in files:
        with open(file, "rb") as f:
            digest.update(hashlib.file_digest(f, "sha256").digest())
    return digest.hexdigest()[:16]


def build_features(cache: CachedRecording, encoder_key: str, encode: Encoder, batch: int = 64,
                   camera: str = "static") -> FeatureArray:
    """The camera's features of every cached frame by this encoder: reused when built already, computed
    now (batch images per call of encode) when missing or of another FEATURES_VERSION."""
    if batch < 1:
        raise ValueError(f"the batch must hold at least one image, not {batch}")
    folder = _folder(cache, encoder_key, camera)
    try:
        return _load(folder, cache, encoder_key, camera)
    except CacheError:  # missing, or another version: built again
        pass
    build_folder(folder, lambda temporary: _encode_into(temporary, cache, encoder_key, encode, batch, camera))
    return _load(folder, cache, encoder_key, camera)


def open_features(cache: CachedRecording, encoder_key: str, camera: str = "static") -> FeatureArray:
    """The camera's features by this encoder, built earlier; CacheError if they are missing or of another
    FEATURES_VERSION."""
    return _load(_folder(cache, encoder_key, camera), cache, encoder_key, camera)


def _folder(cache: CachedRecording, key: str, camera: str) -> Path:
    if camera not in CAMERAS:
        raise ValueError(f"no camera {camera!r}; the cameras are {', '.join(CAMERAS)}")
    if not _KEY.fullmatch(key):
        raise ValueError(f"an encoder key is 1-64 letters, digits, '_', '-' or '.' (not first), not {key!r}")
    return cache.folder / "features" / f"{camera}-{key}"


def _load(folder: Path, cache: CachedRecording, key: str, camera: str) -> FeatureArray:
    what = f"the {camera} camera's features of encoder {key} in {cache.folder}"
    if not (folder / "meta.json").is_file():
        raise CacheError(f"{what} are not built yet; build them first")
    try:
        meta = json.loads((folder / "meta.json").read_text())
        version = meta.get("version") if isinstance(meta, dict) else None
        if version != FEATURES_VERSION:
            raise CacheError(f"{what} are of feature format version {version}, this app reads version "
                             f"{FEATURES_VERSION}; build them again")
        array = np.load(folder / "features.npy", mmap_mode="r")
    except (OSError, ValueError) as exc:
        raise CacheError(f"{what} cannot be read ({exc}); build them again") from None
    if array.dtype != np.float16 or array.shape != (cache.frames, meta.get("dim")):
        raise CacheError(f"{what} hold {array.shape} {array.dtype} instead of ({cache.frames}, "
                         f"{meta.get('dim')}) float16; build them again")
    return FeatureArray(folder, camera, key, array)


def _encode_into(temporary: Path, cache: CachedRecording, key: str, encode: Encoder, batch: int,
                 camera: str) -> None:
    """Every frame's features into features.npy and meta.json of the folder being built."""
    images = cache[f"rgb_{camera}"]
    if cache.frames == 0:
        raise CacheError(f"{cache.folder} holds no frames to encode")
    out = None
    for start in range(0, cache.frames, batch):
        chunk = np.asarray(images[start:start + batch])
        rows = np.asarray(encode(chunk))
        width = None if out is None else out.shape[1]  # every batch's rows as wide as the first's
        if rows.ndim != 2 or len(rows) != len(chunk) or rows.shape[1] == 0 or width not in (None, rows.shape[1]):
            raise CacheError(f"the encoder returned an array of shape {rows.shape} for {len(chunk)} images; it "
                             f"must return one row of {width or 'D'} features per image")
        if out is None:
            out = np.lib.format.open_memmap(temporary / "features.npy", mode="w+", dtype=np.float16,
                                            shape=(cache.frames, rows.shape[1]))
        with np.errstate(over="ignore"):  # beyond float16's +-65504 becomes inf, refused just below
            half = rows.astype(np.float16)
        if not np.isfinite(half).all():
            raise CacheError(f"the encoder returned values that float16 cannot hold (NaN, inf or beyond "
                             f"+-65504) for frames {start}..{start + len(chunk) - 1}; check the checkpoint")
        out[start:start + len(chunk)] = half
    out.flush()
    meta = {"version": FEATURES_VERSION, "encoder_key": key, "camera": camera, "frames": cache.frames,
            "dim": int(out.shape[1])}
    del out
    (temporary / "meta.json").write_text(json.dumps(meta, indent=2))
