"""Training the affordance model: `hulc2-app train affordance`.

Each run writes models/<run>/ (training/run_folder.py): config.json (model, training settings, seed,
depth normalisation, language model, format version), model.pt (the best weights by validation
selection score, see runs.py), metrics.jsonl (one line per evaluation, for the Train tab's plots) and
metrics.json (the best evaluation). "Best" is the lowest selection score: the pixel and depth errors,
each divided by its target, summed, so the kept checkpoint is good at both where and how far. Progress
goes to the given log as JSON lines (training/events.py), which the Train tab's job runner reads. The
device, the processes under torchrun, the schedule and the budget are the training runtime's
(hulc2_app/training/).
"""

from __future__ import annotations

import sys
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch
from torch import nn

from hulc2_app.affordance.approach_style import approach_styles, write_styles
from hulc2_app.affordance.colour_swap import colour_swapped, swap_colours
from hulc2_app.affordance.config import PIXEL_HEADS, TrainConfig
from hulc2_app.affordance.counterfactual import counterfactuals
from hulc2_app.affordance.dataset import AffordanceData, Samples
from hulc2_app.affordance.model import AffordanceNet, affordance_loss, counterfactual_loss
from hulc2_app.affordance.preprocess import decode_pixel, preprocess, to_model_pixels
from hulc2_app.affordance.runs import FORMAT_VERSION, KIND, load_initial_weights
from hulc2_app.training.augment import random_shift
from hulc2_app.training.device import choose_device, seed_everything
from hulc2_app.training.distributed import Runtime
from hulc2_app.training.events import EventLog
from hulc2_app.training.fit import Validations, set_lr
from hulc2_app.training.run_folder import RunFolder
from hulc2_app.training.schedule import Budget
from hulc2_app.training.settings import ConfigError


def _batch(data: AffordanceData, samples: Samples, index: np.ndarray, texts: list[str],
           embeddings: dict[str, np.ndarray], depth_mean: float, depth_std: float,
           rng: np.random.Generator | None = None, shift_pad: int = 0, swap: np.ndarray | None = None,
           device: torch.device | None = None, away: np.ndarray | None = None) -> tuple[torch.Tensor, ...]:
    """(image, language, label pixel, normalised depth, unshifted label pixel) tensors on the device; rows
    in `swap` are shown colour-swapped (their texts must be colour_swapped already). The depth is learnt at
    the unshifted pixel: a shifted image is a training trick, the camera never moves. Rows in `away` show their
    arm-away render."""
    image = preprocess(data.images(samples, index, away), data.image_size).to(device)
    if swap is not None and swap.any():
        image[swap] = swap_colours(image[swap])
    language = torch.from_numpy(np.stack([embeddings[t] for t in texts])).to(device)
    uv = place = torch.from_numpy(to_model_pixels(samples.uv[index], data.image_size)).to(device)
    if rng is not None and shift_pad > 0:
        image, uv = random_shift(image, place, shift_pad, rng)
    depth = torch.from_numpy((samples.depth[index] - depth_mean) / depth_std).to(device)
    return image, language, uv, depth, place


@torch.no_grad()
def evaluate(model: AffordanceNet, data: AffordanceData, samples: Samples, embeddings: dict[str, np.ndarray],
             depth_mean: float, depth_std: float, batch_size: int = 64) -> dict:
    """Median pixel error (200x200 image) of the argmax and median depth error (m) of mu, in eval mode; the
    model is left in the mode it came in (a predictor's stays in eval mode for the language check after)."""
    training = model.training
    model.eval()
    pixel_errors, depth_errors = [], []
    device = next(model.parameters()).device
    for start in range(0, len(samples), batch_size):
        index = np.arange(start, min(start + batch_size, len(samples)))
        image, language, *_ = _batch(data, samples, index, [samples.text[i] for i in index], embeddings,
                                     depth_mean, depth_std, device=device)
        logits, mu, _ = model(image, language)
        pixel_errors.append(np.linalg.norm(decode_pixel(logits) - samples.uv[index], axis=1))
        depth_errors.append(np.abs(mu.cpu().numpy() * depth_std + depth_mean - samples.depth[index]))
    model.train(training)
    return {"val_pixel_error": float(np.median(np.concatenate(pixel_errors))),
            "val_depth_error_m": float(np.median(np.concatenate(depth_errors)))}


def texts_to_embed(data: AffordanceData) -> list[str]:
    """Every instruction training and validation use, with the colour-swapped and counterfactual ones."""
    train = {t for options in data.train.paraphrases for t in options}
    train |= {colour_swapped(t) for t in train}
    return sorted(train | set(data.val.text) | {c for t in train for c in counterfactuals(t)})


def _pick(options: tuple[str, ...], rng: np.random.Generator) -> str:
    return options[rng.integers(len(options))] if len(options) > 1 else options[0]


def _choose_swaps(texts: list[str], share: float, rng: np.random.Generator) -> tuple[list[str], np.ndarray]:
    """Pick about `share` of the rows to show colour-swapped; returns their new texts and the row mask."""
    mask = rng.random(len(texts)) < share
    return [colour_swapped(t) if m else t for t, m in zip(texts, mask, strict=True)], mask


def _counterfactual_batch(texts: list[str], embeddings: dict[str, np.ndarray], rng: np.random.Generator
                          ) -> tuple[np.ndarray, torch.Tensor]:
    """(rows that have a counterfactual instruction, their embeddings), one drawn at random each."""
    rows, vectors = [], []
    for row, text in enumerate(texts):
        options = counterfactuals(text)
        if options:
            rows.append(row)
            vectors.append(embeddings[options[rng.integers(len(options))]])
    return np.array(rows, dtype=int), torch.from_numpy(np.stack(vectors)) if vectors else torch.zeros(0)


class TrainingPass(nn.Module):
    """The model's forward as a training step runs it: the images encoded once, decoded with their
    instructions (the depth read at `place`) and, on `rows`, with counterfactual ones. One module, so that
    DDP (training/distributed.py) sees both decoder passes and averages their gradients."""

    def __init__(self, model: AffordanceNet, frozen_encoder: bool = False) -> None:
        super().__init__()
        self.model = model
        self.frozen_encoder = frozen_encoder

    def forward(self, image: torch.Tensor, language: torch.Tensor, place: torch.Tensor, rows: np.ndarray,
                other_language: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor | None]:
        if self.frozen_encoder:  # its BatchNorm statistics too stay as they were: they shape the policy's features
            self.model.encoder.eval()
            with torch.no_grad():
                features = self.model.encode(image)
        else:
            features = self.model.encode(image)  # shared by the instruction and its counterfactual
        logits, mu, log_sigma = self.model.decode(features, language, where=place)
        other = self.model.decode([f[rows] for f in features], other_language)[0] if len(rows) else None
        return logits, mu, log_sigma, other


def train_step(step_model: nn.Module, optimiser: torch.optim.Optimizer, config: TrainConfig, image: torch.Tensor,
               language: torch.Tensor, uv: torch.Tensor, depth: torch.Tensor, place: torch.Tensor, rows: np.ndarray,
               other_language: torch.Tensor) -> tuple[float, float, float]:
    """One optimiser step of a TrainingPass (or its DDP wrapper): the affordance loss (heatmap at uv, depth
    at place: the label pixel before any shift), plus the counterfactual loss on `rows` (the samples that
    have a counterfactual instruction, embedded in other_language). Returns (loss, heatmap, depth) losses."""
    if config.counterfactual_weight <= 0:
        rows = rows[:0]
    logits, mu, log_sigma, other_logits = step_model(image, language, place, rows, other_language)
    loss, heat, depth_loss = affordance_loss(logits, mu, log_sigma, uv, depth)
    if other_logits is not None:
        loss = loss + config.counterfactual_weight * counterfactual_loss(logits[rows], other_logits, uv[rows])
    optimiser.zero_grad()
    loss.backward()
    optimiser.step()
    return loss.item(), heat.item(), depth_loss.item()


def _parameter_groups(model: AffordanceNet, config: TrainConfig) -> list[dict]:
    """The optimiser's groups: everything that learns at lr, a pixel depth head at depth_lr (both follow the
    schedule); a frozen encoder's weights are in none."""
    head = []
    if config.model.depth_head in PIXEL_HEADS:
        head = [*model.depth_at.parameters(), *(model.depth_words.parameters() if model.depth_words else ())]
    own = {id(p) for p in head}
    if config.image_encoder == "frozen":
        own |= {id(p) for p in model.encoder.parameters()}
    groups = [{"params": [p for p in model.parameters() if id(p) not in own], "lr_scale": 1.0}]
    return groups + ([{"params": head, "lr_scale": config.depth_lr / config.lr}] if head else [])


def selection_score(metrics: dict, config: TrainConfig) -> float:
    """Pixel and depth errors relative to their targets, summed (lower is better; 2.0 = both on target)."""
    return (metrics["val_pixel_error"] / config.target_pixel_error
            + metrics["val_depth_error_m"] / config.target_depth_error_m)


def start_model(config: TrainConfig, init: str | Path | None = None) -> AffordanceNet:
    """A new model, started from the run `init`'s weights where its names and shapes fit (a new depth head
    starts fresh); ConfigError when none of the run's image encoder fits, or a frozen encoder would not come whole from it."""
    seed_everything(config.seed)
    model = AffordanceNet(config.model)
    fresh = load_initial_weights(model, init) if init is not None else None
    # --init is for starting from a run's image encoder: one that fits nowhere (another image size or width) is a
    # mistake, not a run to start fresh from (a BatchNorm's step count fits any width: only sized weights count)
    sized = [k for k, v in model.state_dict().items() if k.startswith("encoder.") and v.ndim > 0]
    if fresh is not None and set(sized) <= set(fresh):
        raise ConfigError(f"no weight of {init}'s image encoder fits this model (another image size or width): choose "
                          "a run of the same image size and width, or train without --init")
    if config.image_encoder == "frozen":
        if fresh is None or any(k.startswith("encoder.") for k in fresh):
            raise ConfigError("a frozen image encoder needs --init: a run of the same image size and width to take "
                              "it from", "image_encoder")
        model.encoder.requires_grad_(False)
    return model


def train(data: AffordanceData, embeddings: dict[str, np.ndarray], out: str | Path, config: TrainConfig,
          language_model: str, log=sys.stdout, runtime: Runtime | None = None, init: str | Path | None = None
          ) -> dict:
    """Train, validating every eval_every_steps (at epoch ends); the model with the best selection_score
    is kept. With a minutes budget no epoch starts that would end, validated, past it, and one that would is cut
    short at the budget (validated, then the run ends). `runtime` is this
    process's device and place under torchrun (training/distributed.py); by default one process on
    config.device. `init`: a run to start from (start_model). Returns the kept evaluation (empty on ranks
    other than 0, which do not validate)."""
    runtime = runtime or Runtime(choose_device(config.device))
    if config.batch_size < runtime.world_size:
        raise ConfigError(f"batch size must be at least the number of training processes ({runtime.world_size})")
    model = start_model(config, init).to(runtime.device)
    rng = np.random.default_rng(config.seed + runtime.rank)  # rank 0 draws the epoch orders (Runtime.shared)
    optimiser = torch.optim.Adam(_parameter_groups(model, config), lr=config.lr)
    step_model = runtime.wrap(TrainingPass(model, frozen_encoder=config.image_encoder == "frozen"))
    depth_mean = float(np.mean(data.train.depth))
    depth_std = float(np.std(data.train.depth) + 1e-3)
    run = RunFolder(out) if runtime.is_main else None
    events = EventLog(log if runtime.is_main else None)
    if run is not None:
        write_styles(run.path, approach_styles(data.train))
        run.write_config({"format_version": FORMAT_VERSION, "kind": KIND, "language_model": language_model,
                          "depth_mean": depth_mean, "depth_std": depth_std, "train": asdict(config),
                          "model": config.model.to_dict(), "train_samples": len(data.train),
                          "val_samples": len(data.val), "init": None if init is None else str(init),
                          "device": str(runtime.device),
                          "processes": runtime.world_size})
    steps_per_epoch = max(1, len(data.train) // config.batch_size)
    total = config.epochs * steps_per_epoch
    budget = Budget(total, config.minutes)
    validations = Validations(run, events, budget, model, "score")
    step = 0
    eval_interval = min(config.eval_every_steps, max(1, total // 10))
    since_eval = 0
    try:
        for epoch in range(1, config.epochs + 1):
            epoch_started = time.perf_counter()
            order = runtime.shared(rng.permutation(len(data.train)))
            losses = []
            over = False
            for b in range(steps_per_epoch):
                step_started = time.perf_counter()
                index = order[b * config.batch_size:(b + 1) * config.batch_size][runtime.rows()]
                set_lr(optimiser, config.lr, config.lr_floor, budget.progress(step))
                texts, swap = _choose_swaps([_pick(data.train.paraphrases[i], rng) for i in index],
                                            config.colour_swap, rng)
                away = rng.random(len(index)) < config.arm_away if data.arm_away is not None else None
                batch = _batch(data, data.train, index, texts, embeddings, depth_mean, depth_std, rng,
                               config.shift_pad, swap, runtime.device, away)
                rows, other = _counterfactual_batch(texts, embeddings, rng)
                loss, heat, depth_loss = train_step(step_model, optimiser, config, *batch, rows,
                                                    other.to(runtime.device))
                losses.append(float(loss))
                step += 1
                events.step(step, total, epoch, budget.progress(step), budget.elapsed_s, loss=loss,
                            heatmap_loss=heat, depth_loss=depth_loss)
                # a minutes budget that ends inside this epoch: validate what was learnt and stop there
                if config.minutes is not None and validations.would_overrun(runtime, time.perf_counter() - step_started):
                    over = True
                    break
            epoch_s = time.perf_counter() - epoch_started
            since_eval += steps_per_epoch
            # stop when another epoch and its validation would end past the budget, validating first
            over = over or validations.would_overrun(runtime, epoch_s)
            if not (since_eval >= eval_interval or epoch == config.epochs or over):
                continue
            since_eval = 0
            validations({"epoch": epoch, "step": step, "train_loss": float(np.mean(losses))},
                        lambda: evaluate(model, data, data.val, embeddings, depth_mean, depth_std),
                        lambda metrics: selection_score(metrics, config))
            if over:
                break
    finally:
        if run is not None:
            run.close()
    return run.best if run is not None else {}  # ranks other than 0 keep no run folder
