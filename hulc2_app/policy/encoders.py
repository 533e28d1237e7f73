"""Frozen image encoders: every cached frame of a camera turned into one feature vector, once.

The policy trains on rows of floats (record/features.py arrays) instead of images: end-to-end image
training of 32-frame windows runs at ~4 windows/s on two cores. Each camera has its encoder:

- static camera: the trained affordance model's encoder (HULC++ freezes its static encoder too; ours
  already knows where things are), cut after a stage and read out as an average-pooled grid. The
  default `l2g4` (stage 2, 4 x 4 grid, 512 values) was chosen by ridge probes from features to block
  positions, drawer, door, lights and TCP on independent random scenes (docs/ARCHITECTURE.md): the
  global average of the last stage, the paper's readout for a ResNet, loses where things are.
- gripper camera: GripperNet, HULC's gripper conv stack, pre-trained for a few minutes on play frames to
  say where every object is relative to the hand (block, handle, knob and button positions in the
  hand's frame, taken from the recorded state, weighted by nearness), then frozen
  (policy/gripper_encoder.py). Any affordance run can be read out on the gripper images instead.

An encoder's key names its feature arrays, so a retrained encoder gets new arrays and never reads the old
ones: for the gripper encoder a hash of its checkpoint's files (features.encoder_key), for an affordance run a hash
of the weights the readout runs and the input size, plus the readout, so an affordance run whose decoder or depth
head was retrained on a frozen encoder (`train affordance --image-encoder frozen`) keeps its policies valid. Live
frames are resized to the cache's size first (record/cache.py resize_image), so the app feeds a policy what training fed it.
"""

from __future__ import annotations

import hashlib
import json
import re
from collections.abc import Mapping
from dataclasses import asdict
from pathlib import Path
from typing import Protocol

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from hulc2_app.affordance.preprocess import preprocess
from hulc2_app.affordance.runs import build_model, read_config
from hulc2_app.policy.gripper_encoder import EncoderError, GripperEncoder
from hulc2_app.record.cache import CacheConfig, CachedRecording, resize_image
from hulc2_app.record.features import CAMERAS, FeatureArray, build_features
from hulc2_app.training.checkpoint import load_weights
from hulc2_app.training.device import choose_device
from hulc2_app.training.run_folder import CONFIG, WEIGHTS

DEFAULT_READOUT = "l2g4"
_READOUT = re.compile(r"l([1-4])g([1-8])")  # stage 1..4 of the ResNet, pooled to a g x g grid
BATCH = 256  # frames per encoder call when building feature arrays


class ImageEncoder(Protocol):
    """One camera's frozen encoder: uint8 (N, S, S, 3) frames at the cache's size -> float32 (N, dim)."""

    key: str
    dim: int

    def __call__(self, images: np.ndarray) -> np.ndarray:
        ...


# ----------------------------------------------------------------------------------------------- static
def parse_readout(name: str) -> tuple[int, int]:
    """`l<stage>g<grid>` -> (stage 1..4, grid 1..8); EncoderError for any other name."""
    match = _READOUT.fullmatch(str(name))
    if match is None:
        raise EncoderError(f"unknown readout {name!r}: a readout is l<stage>g<grid>, stage 1-4 of the encoder and a "
                           f"grid of 1-8 cells a side, e.g. {DEFAULT_READOUT}")
    return int(match[1]), int(match[2])


class AffordanceReadout:
    """An affordance run's encoder, cut after a stage and average-pooled to a grid (stage 2 at 4 x 4: 2w x 16
    values for width w). Frames are resized to the model's input size as preprocess() does for the model."""

    def __init__(self, folder: str | Path, readout: str = DEFAULT_READOUT, device: str = "cpu") -> None:
        folder = Path(folder)
        self.stage, self.grid = parse_readout(readout)
        meta = read_config(folder)  # CheckpointError: missing, not JSON, another format version
        model = build_model(meta, folder)
        load_weights(model, folder / WEIGHTS)
        self.image_size = model.config.image_size
        self.device = choose_device(device)
        encoder = model.encoder
        self.layers = nn.Sequential(encoder.stem, encoder.pool, *encoder.layers[: self.stage]).to(self.device).eval()
        self.mean, self.std = model.mean.to(self.device), model.std.to(self.device)
        self.key = f"{readout_key(self.layers, self.image_size)}-{readout}"
        self.dim = encoder.channels[self.stage] * self.grid ** 2

    @torch.inference_mode()
    def __call__(self, images: np.ndarray) -> np.ndarray:
        x = preprocess(images, self.image_size).to(self.device)
        h = self.layers((x - self.mean) / self.std)
        return F.adaptive_avg_pool2d(h, self.grid).flatten(1).float().cpu().numpy()


def readout_key(layers: nn.Module, image_size: int) -> str:
    """A hash of everything a readout's features depend on: its layers' weights and statistics, by name, and
    the input size."""
    digest = hashlib.sha256(str(image_size).encode())
    for name, value in layers.state_dict().items():
        digest.update(name.encode())
        digest.update(value.detach().cpu().contiguous().numpy().tobytes())
    return digest.hexdigest()[:16]


def encoder_folder(stored: str, run: str | Path) -> Path:
    """Where a policy run's encoder is now. Runs record it as given at training time (often relative to the
    folder training ran from), so a relative one is looked for from the run, then as the run's sibling in
    its models folder (where training puts runs), then from here: the app and `eval` work from any folder."""
    path, run = Path(stored), Path(run)
    if path.is_absolute():
        return path
    for candidate in (run / path, run.parent / path.name, path):
        if (candidate / CONFIG).is_file():
            return candidate
    return path


def load_encoder(folder: str | Path, readout: str = DEFAULT_READOUT, device: str = "cpu") -> ImageEncoder:
    """The encoder a run folder holds: a gripper encoder, or an affordance run read out by `readout`;
    EncoderError or CheckpointError (training/checkpoint.py: damaged weights, another version) says what is wrong."""
    folder = Path(folder)
    if not (folder / CONFIG).is_file():
        raise EncoderError(f"no encoder checkpoint at {folder} (no {CONFIG}); train it or choose another run folder")
    try:
        kind = json.loads((folder / CONFIG).read_text()).get("kind")
    except (json.JSONDecodeError, UnicodeDecodeError, AttributeError):
        kind = None  # the reader of either kind says what is wrong
    return AffordanceReadout(folder, readout, device) if kind == "affordance" else GripperEncoder(folder, device)


class FeatureEncoders:
    """The frozen encoders of both cameras, as training (a FeatureSource: cached frames -> feature arrays) and
    the live agent (a LiveEncoder: one native frame -> its features, resized as the cache resized it) see them."""

    def __init__(self, encoders: Mapping[str, ImageEncoder], cache_config: CacheConfig = CacheConfig(),
                 sources: Mapping[str, dict] | None = None) -> None:
        missing = set(CAMERAS) - set(encoders)
        if missing:
            raise EncoderError(f"no encoder for the {', '.join(sorted(missing))} camera")
        self.encoders = dict(encoders)
        self.cache_config = cache_config
        # where each camera's encoder was loaded from (run folder, readout): a policy's run records it, so
        # whatever runs the policy later loads the same encoders (for_policy)
        self.sources = dict(sources or {})

    @classmethod
    def load(cls, static: str | Path, gripper: str | Path, static_readout: str = DEFAULT_READOUT,
             gripper_readout: str = DEFAULT_READOUT, cache_config: CacheConfig = CacheConfig(),
             device: str = "cpu") -> FeatureEncoders:
        """The encoders in two run folders (the readouts apply where a folder is an affordance run)."""
        return cls({"static": load_encoder(static, static_readout, device),
                    "gripper": load_encoder(gripper, gripper_readout, device)}, cache_config,
                   {"static": {"folder": str(static), "readout": static_readout},
                    "gripper": {"folder": str(gripper), "readout": gripper_readout}})

    @classmethod
    def for_policy(cls, meta: dict, run: str | Path, device: str = "cpu") -> FeatureEncoders | None:
        """The encoders the policy run in folder `run` (its config.json, `meta`) was trained with; None for a
        state policy. EncoderError when they are gone or were retrained since (their keys no longer match)."""
        sources, keys = meta.get("encoders"), meta.get("features")
        if not keys:
            return None
        if not isinstance(sources, dict) or set(sources) != set(CAMERAS):
            raise EncoderError("the policy run does not say which encoders it was trained with; train it again")
        try:
            encoders = cls.load(encoder_folder(sources["static"]["folder"], run),
                                encoder_folder(sources["gripper"]["folder"], run),
                                sources["static"]["readout"], sources["gripper"]["readout"],
                                CacheConfig(**meta.get("cache") or {}), device)
        except (KeyError, TypeError) as exc:
            raise EncoderError(f"the policy run's encoder entry is malformed ({exc}); train it again") from None
        for camera in CAMERAS:
            if encoders.key(camera) != keys.get(camera):
                raise EncoderError(f"the {camera} encoder in {sources[camera]['folder']} changed since the policy "
                                   "was trained on its features; restore it or train the policy again")
        return encoders

    def key(self, camera: str) -> str:
        """The encoder key of this camera's feature arrays."""
        return self._encoder(camera).key

    def dim(self, camera: str) -> int:
        return self._encoder(camera).dim

    def size(self, camera: str) -> int:
        """The cached image size this camera's frames are encoded at."""
        self._encoder(camera)  # EncoderError for a camera there is none of
        return self.cache_config.static_size if camera == "static" else self.cache_config.gripper_size

    def encode_batch(self, camera: str, images: np.ndarray) -> np.ndarray:
        """uint8 (N, S, S, 3) frames at the cache's size -> float32 (N, D) features."""
        images = np.asarray(images)
        size = self.size(camera)
        if images.dtype != np.uint8 or images.ndim != 4 or images.shape[1:] != (size, size, 3):
            raise EncoderError(f"the {camera} encoder takes uint8 frames of shape (N, {size}, {size}, 3) (the "
                               f"cache's size), not {images.dtype} {images.shape}")
        return self._encoder(camera)(images)

    def encode(self, camera: str, image: np.ndarray) -> np.ndarray:
        """(D,) features of one live uint8 (H, W, 3) frame at any size (the camera's 200 or 84 px): resized to the
        cache's size first, so it is encoded as its cached copy was in training."""
        image = np.ascontiguousarray(image)
        if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
            raise EncoderError(f"a live {camera} frame is a uint8 (H, W, 3) image, not {image.dtype} {image.shape}")
        return self.encode_batch(camera, resize_image(image, self.size(camera))[None])[0]

    def build(self, cache: CachedRecording) -> dict[str, FeatureArray]:
        """Both cameras' feature arrays of a cached recording, built now where missing (features.py)."""
        sizes = cache.meta.get("config", {})
        if (sizes.get("static_size"), sizes.get("gripper_size")) != (self.cache_config.static_size,
                                                                     self.cache_config.gripper_size):
            raise EncoderError(f"{cache.folder} caches frames at {sizes}, these encoders read "
                               f"{asdict(self.cache_config)}; cache the recording at their sizes")
        return {camera: build_features(cache, self.key(camera), self._encoder(camera), BATCH, camera)
                for camera in CAMERAS}

    def arrays(self, cache: CachedRecording) -> dict[str, np.ndarray]:
        """(frames, D) float16 features of both cameras (built where missing): what the policy trains on."""
        return {camera: features.array for camera, features in self.build(cache).items()}

    def _encoder(self, camera: str) -> ImageEncoder:
        try:
            return self.encoders[camera]
        except KeyError:
            raise EncoderError(f"no camera {camera!r}; the cameras are {', '.join(CAMERAS)}") from None

