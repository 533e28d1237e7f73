"""The gripper camera's frozen encoder: GripperNet, pre-trained on play frames, then frozen.

HULC's gripper conv stack (the paper of Mees et al. 2022) learns, in a few minutes on play, to say where
every object is relative to the hand (block, handle, knob and button positions in the hand's frame, taken
from the recorded state and weighted by nearness), which is what a policy acting near an object needs;
docs/experiments.md has the probes that chose it over random weights and the affordance encoder.
`train_gripper_encoder` writes a run folder (`train gripper-encoder`); GripperEncoder reads it back.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any, TextIO

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from hulc2_app.affordance.preprocess import preprocess
from hulc2_app.errors import Hulc2Error
from hulc2_app.policy.config import GripperEncoderConfig, GripperTrainConfig
from hulc2_app.record.cache import CachedRecording
from hulc2_app.record.features import encoder_key
from hulc2_app.sim import layout
from hulc2_app.sim.rotations import euler_to_mat
from hulc2_app.training.augment import random_shift
from hulc2_app.training.checkpoint import CheckpointError, check_kept, check_weights, kept_figure, load_weights
from hulc2_app.training.device import choose_device, seed_everything
from hulc2_app.training.events import EventLog
from hulc2_app.training.fit import Validations, set_lr
from hulc2_app.training.model_kind import Metric, ModelKind
from hulc2_app.training.run_folder import CONFIG, WEIGHTS, RunFolder, RunKind, read_run_config
from hulc2_app.training.schedule import Budget

GRIPPER_KIND = "gripper_encoder"
FORMAT_VERSION = 1
EVAL_BATCH = 256  # validation frames per forward pass


class EncoderError(Hulc2Error, RuntimeError):
    """An image encoder that cannot be loaded or fed; the message says why and what to do."""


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
    return read_run_config(folder, GRIPPER_KIND, FORMAT_VERSION, EncoderError, "gripper encoder")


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
    validations = Validations(run, events, budget, model, "val_loss")
    losses = []
    try:
        for step in range(1, config.steps + 1):
            step_started = time.perf_counter()
            model.train()
            set_lr(optimiser, config.lr, config.lr_floor, budget.progress(step - 1))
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
            # as the other trainers: stop before another step and a validation would end past the budget
            done = step == config.steps or budget.would_overrun(time.perf_counter() - step_started + validations.last_s)
            events.step(step, config.steps, 1, budget.progress(step), budget.elapsed_s, loss=losses[-1])
            if step % config.eval_every_steps == 0 or done:
                validations({"step": step, "train_loss": float(np.mean(losses))},
                            lambda: _validate(model, frames, split, mean_t, std_t, device))
                losses = []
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
        for start in range(split[k], cache.frames, EVAL_BATCH * stride):
            index = np.arange(start, min(start + EVAL_BATCH * stride, cache.frames), stride)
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


def check_gripper_run(folder: str | Path) -> dict:
    """A gripper encoder run's config, checked to build and its weights to fit (EncoderError saying why not)."""
    meta = read_gripper_config(folder)
    try:
        with torch.device("meta"):
            model = GripperNet(GripperEncoderConfig(**meta["model"]))
        check_weights(model, Path(folder) / WEIGHTS)
        check_kept(folder, ("val_loss",))  # the block error is NaN where no block came near
    except (KeyError, TypeError, ValueError) as exc:
        raise EncoderError(f"{Path(folder) / CONFIG} describes an encoder this version cannot build ({exc}); train "
                           "the gripper encoder again") from None
    except CheckpointError as exc:
        raise EncoderError(str(exc)) from None
    return meta


def _summary(best: dict) -> str:
    """A kept validation in words: the loss and the nearest block's error in the hand's frame."""
    return f"{kept_figure(best, 'val_loss')} loss  {kept_figure(best, 'val_near_block_error_cm')} cm to the nearest block"


def gripper_configs(values: Mapping[str, Any]) -> GripperTrainConfig:
    """The training config for settings given by field name (the command line's or the Train tab's form's)."""
    return GripperTrainConfig(**values)


GRIPPER_RUNS = RunKind(GRIPPER_KIND, check_gripper_run, EncoderError, _summary, score="val_loss")
_LOSS, _NEAR = Metric("val_loss", "loss", ""), Metric("val_near_block_error_cm", "nearest block", "cm")
MODEL = ModelKind(GRIPPER_KIND, "gripper-encoder", GRIPPER_RUNS, "Use for policy training", (GripperTrainConfig,),
                  gripper_configs, (_LOSS, _NEAR), (_LOSS, _NEAR), axis="step")
