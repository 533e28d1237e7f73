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
  (`train_gripper_encoder`). Any affordance run can be read out on the gripper images instead.

An encoder's key (features.encoder_key of its checkpoint's files, plus the readout) names its feature
arrays, so a retrained encoder gets new arrays and never reads the old ones. Live frames are resized to
the cache's size first (record/cache.py resize_image), so the app feeds a policy what training fed it.
"""

from __future__ import annotations

import json
import re
import sys
from collections.abc import Mapping, Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Protocol, TextIO

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from hulc2_app.affordance.preprocess import preprocess
from hulc2_app.affordance.runs import build_model, load_weights, read_config, save_weights
from hulc2_app.affordance.train import random_shift
from hulc2_app.errors import Hulc2Error
from hulc2_app.policy.config import GripperEncoderConfig, GripperTrainConfig
from hulc2_app.record.cache import CacheConfig, CachedRecording, resize_image
from hulc2_app.record.features import CAMERAS, FeatureArray, build_features, encoder_key
from hulc2_app.sim import layout
from hulc2_app.sim.rotations import euler_to_mat
from hulc2_app.training.device import choose_device, seed_everything
from hulc2_app.training.events import EventLog
from hulc2_app.training.run_folder import CONFIG, WEIGHTS, RunFolder
from hulc2_app.training.schedule import Budget, cosine_lr

GRIPPER_KIND = "gripper_encoder"
FORMAT_VERSION = 1
DEFAULT_READOUT = "l2g4"
_READOUT = re.compile(r"l([1-4])g([1-8])")  # stage 1..4 of the ResNet, pooled to a g x g grid
BATCH = 256  # frames per encoder call when building feature arrays


class EncoderError(Hulc2Error, RuntimeError):
    """An image encoder that cannot be loaded or fed; the message says why and what to do."""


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
        self.key = f"{encoder_key(folder / CONFIG, folder / WEIGHTS)}-{readout}"
        self.dim = encoder.channels[self.stage] * self.grid ** 2

    @torch.inference_mode()
    def __call__(self, images: np.ndarray) -> np.ndarray:
        x = preprocess(images, self.image_size).to(self.device)
        h = self.layers((x - self.mean) / self.std)
        return F.adaptive_avg_pool2d(h, self.grid).flatten(1).float().cpu().numpy()


# ---------------------------------------------------------------------------------------------- gripper
# What the gripper encoder learns to say: where the blocks, the drawer's handle, the door's knob and the
# buttons are in the hand's frame.
POINTS = len(layout.BLOCKS) + 2 + len(layout.LIGHTS)
TARGETS = 3 * POINTS + 2  # each point in the hand's frame, the gripper's width, the TCP's height
NEAR = 0.15  # m: how fast a point's weight falls with its distance from the hand (out of view beyond)


class GripperNet(nn.Module):
    """(N, 3, S, S) images in [0, 1] -> (N, dim) features; `head` maps them to the pre-training targets."""

    def __init__(self, config: GripperEncoderConfig = GripperEncoderConfig()) -> None:
        super().__init__()
        self.config = config
        self.convs = nn.Sequential(nn.Conv2d(3, 32, 8, 4), nn.ReLU(inplace=True), nn.Conv2d(32, 64, 4, 2),
                                   nn.ReLU(inplace=True), nn.Conv2d(64, 64, 3, 1), nn.ReLU(inplace=True), nn.Flatten())
        flat = self.convs(torch.zeros(1, 3, config.image_size, config.image_size)).shape[1]  # at this input size
        self.fc = nn.Linear(flat, config.dim)
        self.head = nn.Linear(config.dim, TARGETS)

    def features(self, image: torch.Tensor) -> torch.Tensor:
        return F.relu(self.fc(self.convs(image * 2.0 - 1.0)))  # [-1, 1] inputs, as HULC's

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        return self.head(self.features(image))


def _points(scene_obs: np.ndarray) -> np.ndarray:
    """(N, POINTS, 3) world positions of what the hand works on: the blocks, the drawer's handle, the door's
    knob and the buttons."""
    n = len(scene_obs)
    blocks = [scene_obs[:, 8 + 6 * i: 11 + 6 * i] for i in range(len(layout.BLOCKS))]
    handle = np.tile(layout.DRAWER_HANDLE, (n, 1)) - np.outer(scene_obs[:, 0], [1.0, 0.0, 0.0])
    knob = np.tile(layout.SLIDER_KNOB, (n, 1)) + np.outer(scene_obs[:, 1], [0.0, 1.0, 0.0])
    buttons = [np.tile([*layout.BUTTONS[c], layout.BUTTON_TOP_Z], (n, 1)) for c in layout.LIGHTS]
    return np.stack([*blocks, handle, knob, *buttons], axis=1)


def egocentric_targets(robot_obs: np.ndarray, scene_obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The gripper encoder's pre-training targets (N, TARGETS) and their weights: every point in the hand's
    frame (weight exp(-distance / NEAR): what the camera sees counts), the gripper width and the TCP height."""
    robot_obs, scene_obs = np.asarray(robot_obs, np.float64), np.asarray(scene_obs, np.float64)
    rot = np.stack([euler_to_mat(e) for e in robot_obs[:, 3:6]])  # hand to world
    relative = np.einsum("nji,npj->npi", rot, _points(scene_obs) - robot_obs[:, None, :3])
    weight = np.exp(-np.linalg.norm(relative, axis=2) / NEAR)
    n = len(robot_obs)
    targets = np.concatenate([relative.reshape(n, -1), robot_obs[:, 6:7], robot_obs[:, 2:3]], axis=1)
    weights = np.concatenate([np.repeat(weight, 3, axis=1), np.ones((n, 2))], axis=1)
    return targets.astype(np.float32), weights.astype(np.float32)


def read_gripper_config(folder: str | Path) -> dict:
    """A gripper encoder run's config.json, checked to be one this version reads."""
    folder = Path(folder)
    if not (folder / CONFIG).is_file() or not (folder / WEIGHTS).is_file():
        raise EncoderError(f"{folder} is not an encoder checkpoint (needs {CONFIG} and {WEIGHTS}); train the gripper "
                           "encoder first or choose its run folder")
    try:
        meta = json.loads((folder / CONFIG).read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise EncoderError(f"{folder / CONFIG} is not valid JSON ({exc}); train the gripper encoder again") from None
    if not isinstance(meta, dict) or meta.get("kind") != GRIPPER_KIND:
        kind = meta.get("kind") if isinstance(meta, dict) else None
        raise EncoderError(f"{folder} holds a model of kind {kind!r}, not a gripper encoder; choose its run folder")
    if meta.get("format_version") != FORMAT_VERSION:
        raise EncoderError(f"{folder} was written by another version (format {meta.get('format_version')!r}, this app "
                           f"reads {FORMAT_VERSION}); train the gripper encoder again")
    return meta


class GripperEncoder:
    """A trained GripperNet's features."""

    def __init__(self, folder: str | Path, device: str = "cpu") -> None:
        folder = Path(folder)
        meta = read_gripper_config(folder)
        try:
            config = GripperEncoderConfig(**meta["model"])
        except (KeyError, TypeError, ValueError) as exc:
            raise EncoderError(f"{folder / CONFIG} describes an encoder this version cannot build ({exc}); train "
                               "the gripper encoder again") from None
        self.model = GripperNet(config)
        load_weights(self.model, folder / WEIGHTS)  # CheckpointError: not a plain state_dict, or other shapes
        self.device = choose_device(device)
        self.model.to(self.device).eval()
        self.image_size = config.image_size
        self.key = encoder_key(folder / CONFIG, folder / WEIGHTS)
        self.dim = config.dim

    @torch.inference_mode()
    def __call__(self, images: np.ndarray) -> np.ndarray:
        return self.model.features(preprocess(images, self.image_size).to(self.device)).float().cpu().numpy()


def load_encoder(folder: str | Path, readout: str = DEFAULT_READOUT, device: str = "cpu") -> ImageEncoder:
    """The encoder a run folder holds: a gripper encoder, or an affordance run read out by `readout`;
    EncoderError or CheckpointError (affordance/runs.py: damaged weights, another version) says what is wrong."""
    folder = Path(folder)
    if not (folder / CONFIG).is_file():
        raise EncoderError(f"no encoder checkpoint at {folder} (no {CONFIG}); train it or choose another run folder")
    try:
        kind = json.loads((folder / CONFIG).read_text()).get("kind")
    except (json.JSONDecodeError, UnicodeDecodeError, AttributeError):
        kind = None  # the reader of either kind says what is wrong
    return AffordanceReadout(folder, readout, device) if kind == "affordance" else GripperEncoder(folder, device)


def train_gripper_encoder(caches: Sequence[CachedRecording], out: str | Path,
                          config: GripperTrainConfig = GripperTrainConfig(),
                          model_config: GripperEncoderConfig = GripperEncoderConfig(),
                          log: TextIO | None = sys.stdout) -> dict:
    """Pre-train GripperNet on the cached recordings' gripper frames to predict egocentric_targets, for the
    budget; the weights with the lowest validation loss are kept in the run folder `out`. Returns their
    evaluation (validation loss, median error of the nearest block's position in the hand's frame)."""
    if not caches:
        raise EncoderError("no cached recordings to train the gripper encoder on; record or collect play first")
    sizes = {int(c["rgb_gripper"].shape[1]) for c in caches}
    if sizes != {model_config.image_size}:
        raise EncoderError(f"the caches hold {sorted(sizes)} px gripper frames, the encoder is for "
                           f"{model_config.image_size} px; cache the recordings at that size")
    seed_everything(config.seed)
    rng = np.random.default_rng(config.seed)
    device = choose_device(config.device)
    frames = [(c, egocentric_targets(c["robot_obs"], c["scene_obs"])) for c in caches]
    split = [int(c.frames * (1 - config.val_fraction)) for c in caches]
    if min(split) < 1 or any(s >= c.frames for s, c in zip(split, caches, strict=True)):
        raise EncoderError("every recording needs frames for training and for validation; record longer play")
    train_targets = np.concatenate([t[:s] for (_, (t, _)), s in zip(frames, split, strict=True)])
    mean, std = train_targets.mean(0), train_targets.std(0) + 1e-3
    model = GripperNet(model_config).to(device)
    optimiser = torch.optim.Adam(model.parameters(), lr=config.lr)
    run = RunFolder(out)
    run.write_config({"format_version": FORMAT_VERSION, "kind": GRIPPER_KIND, "model": asdict(model_config),
                      "train": asdict(config), "target_mean": mean.tolist(), "target_std": std.tolist(),
                      "recordings": [c.meta.get("recording_id") for c in caches],
                      "train_frames": int(sum(split)), "device": str(device)})
    events = EventLog(log)
    mean_t, std_t = torch.from_numpy(mean).to(device), torch.from_numpy(std).to(device)
    budget = Budget(config.steps, config.minutes)
    weights_per_recording = np.array(split, float) / sum(split)
    losses = []
    try:
        for step in range(1, config.steps + 1):
            model.train()
            for group in optimiser.param_groups:
                group["lr"] = cosine_lr(config.lr, 0.05, budget.progress(step - 1))
            which = rng.choice(len(caches), size=config.batch_size, p=weights_per_recording)
            index = np.array([rng.integers(0, split[k]) for k in which])
            image, target, weight = _batch(frames, which, index, device)
            if config.shift_pad:
                image = random_shift(image, torch.zeros(len(image), 2), config.shift_pad, rng)[0]
            loss = _loss(model(image), target, weight, mean_t, std_t)
            optimiser.zero_grad(set_to_none=True)
            loss.backward()
            optimiser.step()
            losses.append(float(loss.detach()))
            done = step == config.steps or budget.progress(step) >= 1.0
            events.step(step, config.steps, 1, budget.progress(step), budget.elapsed_s, loss=losses[-1])
            if step % config.eval_every_steps == 0 or done:
                metrics = {"step": step, "train_loss": float(np.mean(losses)),
                           **_validate(model, frames, split, mean_t, std_t, device), "elapsed_s": budget.elapsed_s}
                losses = []
                run.evaluated(metrics, "val_loss", lambda path: save_weights(model, path))
                events.evaluation(metrics)
            if done:
                break
    finally:
        run.close()
    return run.best


def _batch(frames: list, which: np.ndarray, index: np.ndarray, device: torch.device
           ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    images = np.stack([frames[k][0]["rgb_gripper"][i] for k, i in zip(which, index, strict=True)])
    target = np.stack([frames[k][1][0][i] for k, i in zip(which, index, strict=True)])
    weight = np.stack([frames[k][1][1][i] for k, i in zip(which, index, strict=True)])
    image = torch.from_numpy(images).to(device).permute(0, 3, 1, 2).float() / 255.0
    return image, torch.from_numpy(target).to(device), torch.from_numpy(weight).to(device)


def _loss(prediction: torch.Tensor, target: torch.Tensor, weight: torch.Tensor, mean: torch.Tensor,
          std: torch.Tensor) -> torch.Tensor:
    """Weighted Huber loss on standardised targets."""
    return (F.smooth_l1_loss(prediction, (target - mean) / std, reduction="none") * weight).sum() / weight.sum()


@torch.no_grad()
def _validate(model: GripperNet, frames: list, split: list[int], mean: torch.Tensor, std: torch.Tensor,
              device: torch.device, stride: int = 4) -> dict:
    """Validation loss and the median error (cm) of the nearest block's position in the hand's frame, where
    that block is within NEAR of the hand (in view)."""
    model.eval()
    total, weight_sum, errors = 0.0, 0.0, []
    blocks = 3 * len(layout.BLOCKS)
    for k, (cache, _) in enumerate(frames):
        for start in range(split[k], cache.frames, BATCH * stride):
            index = np.arange(start, min(start + BATCH * stride, cache.frames), stride)
            image, target, weight = _batch(frames, np.full(len(index), k), index, device)
            prediction = model(image)
            total += float(_loss(prediction, target, weight, mean, std)) * float(weight.sum())
            weight_sum += float(weight.sum())
            position = (prediction * std + mean)[:, :blocks].reshape(-1, len(layout.BLOCKS), 3)
            truth = target[:, :blocks].reshape(-1, len(layout.BLOCKS), 3)
            distance = truth.norm(dim=2)
            nearest = distance.argmin(dim=1)
            rows = torch.arange(len(index), device=device)
            error = (position[rows, nearest] - truth[rows, nearest]).norm(dim=1)
            errors.append(error[distance[rows, nearest] < NEAR].cpu().numpy())
    error = np.concatenate(errors)
    return {"val_loss": total / max(weight_sum, 1e-9),
            "val_near_block_error_cm": float(100 * np.median(error)) if len(error) else float("nan")}


# --------------------------------------------------------------------------------------------- together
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
    def for_policy(cls, meta: dict, device: str = "cpu") -> FeatureEncoders | None:
        """The encoders a policy run (its config.json, `meta`) was trained with; None for a state policy.
        EncoderError when they are gone or were retrained since (their keys no longer match)."""
        sources, keys = meta.get("encoders"), meta.get("features")
        if not keys:
            return None
        if not isinstance(sources, dict) or set(sources) != set(CAMERAS):
            raise EncoderError("the policy run does not say which encoders it was trained with; train it again")
        try:
            encoders = cls.load(sources["static"]["folder"], sources["gripper"]["folder"],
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

