"""Training the affordance model: `hulc2-app train affordance`.

Each run writes models/<run>/: config.json (model, training settings, seed, depth normalisation,
language model, format version), model.pt (the best weights by validation selection score, see
runs.py), metrics.jsonl (one line per evaluation, for the Train tab's plots) and metrics.json (the
best evaluation). "Best" is the lowest selection score: the pixel and depth errors, each divided by its
target, summed, so the kept checkpoint is good at both where and how far. Progress goes to stdout (or
the given log) as JSON lines, which the Train tab's job runner reads.
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from hulc2_app.affordance.colour_swap import colour_swapped, swap_colours
from hulc2_app.affordance.config import TrainConfig
from hulc2_app.affordance.counterfactual import counterfactuals
from hulc2_app.affordance.dataset import STATIC_PIXELS, AffordanceData, Samples
from hulc2_app.affordance.model import AffordanceNet, affordance_loss, counterfactual_loss
from hulc2_app.affordance.runs import FORMAT_VERSION, save_weights


def _batch(data: AffordanceData, samples: Samples, index: np.ndarray, texts: list[str],
           embeddings: dict[str, np.ndarray], depth_mean: float, depth_std: float,
           rng: np.random.Generator | None = None, shift_pad: int = 0, swap: np.ndarray | None = None
           ) -> tuple[torch.Tensor, ...]:
    """(image, language, label pixel, normalised depth, unshifted label pixel) tensors; rows in `swap`
    are shown colour-swapped (their texts must be colour_swapped already). The depth is learnt at the
    unshifted pixel: a shifted image is a training trick, the camera never moves."""
    scale = data.image_size / STATIC_PIXELS
    image = torch.from_numpy(data.images(samples, index)).permute(0, 3, 1, 2).float() / 255.0
    if swap is not None and swap.any():
        image[swap] = swap_colours(image[swap])
    language = torch.from_numpy(np.stack([embeddings[t] for t in texts]))
    uv = place = torch.from_numpy(samples.uv[index] * scale)
    if rng is not None and shift_pad > 0:
        image, uv = random_shift(image, place, shift_pad, rng)
    depth = torch.from_numpy((samples.depth[index] - depth_mean) / depth_std)
    return image, language, uv, depth, place


def random_shift(image: torch.Tensor, uv: torch.Tensor, pad: int, rng: np.random.Generator
                 ) -> tuple[torch.Tensor, torch.Tensor]:
    """Shift each image by up to pad pixels (edges replicated) and its label pixel with it."""
    size = image.shape[-1]
    padded = torch.nn.functional.pad(image, (pad, pad, pad, pad), mode="replicate")
    offsets = rng.integers(0, 2 * pad + 1, size=(len(image), 2))
    out = torch.stack([padded[i, :, y:y + size, x:x + size] for i, (x, y) in enumerate(offsets)])
    shifted = uv + torch.from_numpy(pad - offsets).to(uv.dtype)
    return out, shifted.clamp(0, size - 1)


@torch.no_grad()
def evaluate(model: AffordanceNet, data: AffordanceData, samples: Samples, embeddings: dict[str, np.ndarray],
             depth_mean: float, depth_std: float, batch_size: int = 64) -> dict:
    """Median pixel error (200x200 image) of the argmax and median depth error (m) of mu."""
    model.eval()
    pixel_errors, depth_errors = [], []
    scale = STATIC_PIXELS / data.image_size
    for start in range(0, len(samples), batch_size):
        index = np.arange(start, min(start + batch_size, len(samples)))
        image, language, *_ = _batch(data, samples, index, [samples.text[i] for i in index], embeddings,
                                     depth_mean, depth_std)
        logits, mu, _ = model(image, language)
        flat = logits.flatten(1).argmax(dim=1)
        w = logits.shape[-1]
        pred = torch.stack([flat % w, flat // w], dim=1).float().numpy() * scale + scale / 2
        pixel_errors.append(np.linalg.norm(pred - samples.uv[index], axis=1))
        depth_errors.append(np.abs(mu.numpy() * depth_std + depth_mean - samples.depth[index]))
    model.train()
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


def train_step(model: AffordanceNet, optimiser: torch.optim.Optimizer, config: TrainConfig, image: torch.Tensor,
               language: torch.Tensor, uv: torch.Tensor, depth: torch.Tensor, place: torch.Tensor, rows: np.ndarray,
               other_language: torch.Tensor) -> tuple[float, float, float]:
    """One optimiser step: the affordance loss (heatmap at uv, depth at place: the label pixel before any
    shift), plus the counterfactual loss on `rows` (the samples that have a counterfactual instruction,
    embedded in other_language). Returns (loss, heatmap, depth) losses."""
    features = model.encode(image)  # shared by the instruction and its counterfactual
    logits, mu, log_sigma = model.decode(features, language, where=place)
    loss, heat, depth_loss = affordance_loss(logits, mu, log_sigma, uv, depth)
    if config.counterfactual_weight > 0 and len(rows):
        other_logits = model.decode([f[rows] for f in features], other_language)[0]
        loss = loss + config.counterfactual_weight * counterfactual_loss(logits[rows], other_logits, uv[rows])
    optimiser.zero_grad()
    loss.backward()
    optimiser.step()
    return loss.item(), heat.item(), depth_loss.item()


def _parameter_groups(model: AffordanceNet, config: TrainConfig) -> list[dict]:
    """The optimiser's groups: everything at lr, a pixel depth head at depth_lr (both follow the schedule)."""
    head = list(model.depth_at.parameters()) if config.model.depth_head == "pixel" else []
    own = {id(p) for p in head}
    groups = [{"params": [p for p in model.parameters() if id(p) not in own], "lr_scale": 1.0}]
    return groups + ([{"params": head, "lr_scale": config.depth_lr / config.lr}] if head else [])


def learning_rate(config: TrainConfig, progress: float) -> float:
    """Cosine decay from lr to lr * lr_floor as progress (0..1, steps or minutes used) goes to 1, the
    usual schedule for a fixed budget: large steps early, small ones while the last epochs settle."""
    shape = 0.5 * (1.0 + np.cos(np.pi * min(max(progress, 0.0), 1.0)))
    return config.lr * (config.lr_floor + (1.0 - config.lr_floor) * shape)


def selection_score(metrics: dict, config: TrainConfig) -> float:
    """Pixel and depth errors relative to their targets, summed (lower is better; 2.0 = both on target)."""
    return (metrics["val_pixel_error"] / config.target_pixel_error
            + metrics["val_depth_error_m"] / config.target_depth_error_m)


def train(data: AffordanceData, embeddings: dict[str, np.ndarray], out: str | Path, config: TrainConfig,
          language_model: str, log=sys.stdout) -> dict:
    """Train, validating every eval_every_steps (at epoch ends); the model with the best selection_score
    is kept. With a minutes budget no epoch starts that would end, validated, past it."""
    torch.manual_seed(config.seed)
    rng = np.random.default_rng(config.seed)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    model = AffordanceNet(config.model)
    optimiser = torch.optim.Adam(_parameter_groups(model, config), lr=config.lr)
    depth_mean = float(np.mean(data.train.depth))
    depth_std = float(np.std(data.train.depth) + 1e-3)
    meta = {"format_version": FORMAT_VERSION, "kind": "affordance", "language_model": language_model,
            "depth_mean": depth_mean, "depth_std": depth_std, "train": asdict(config),
            "model": config.model.to_dict(), "train_samples": len(data.train), "val_samples": len(data.val)}
    (out / "config.json").write_text(json.dumps(meta, indent=2))
    best: dict = {}
    started = time.perf_counter()
    steps_per_epoch = max(1, len(data.train) // config.batch_size)
    total = config.epochs * steps_per_epoch
    step = 0
    eval_interval = min(config.eval_every_steps, max(1, total // 10))
    since_eval, epoch_s, eval_s = 0, 0.0, 0.0
    with open(out / "metrics.jsonl", "w") as metrics_file:
        for epoch in range(1, config.epochs + 1):
            epoch_started = time.perf_counter()
            order = rng.permutation(len(data.train))
            losses = []
            for b in range(steps_per_epoch):
                index = order[b * config.batch_size:(b + 1) * config.batch_size]
                progress = step / total
                if config.minutes is not None:
                    progress = max(progress, (time.perf_counter() - started) / (config.minutes * 60))
                for group in optimiser.param_groups:
                    group["lr"] = learning_rate(config, progress) * group["lr_scale"]
                texts, swap = _choose_swaps([_pick(data.train.paraphrases[i], rng) for i in index],
                                            config.colour_swap, rng)
                batch = _batch(data, data.train, index, texts, embeddings, depth_mean, depth_std, rng,
                               config.shift_pad, swap)
                rows, other = _counterfactual_batch(texts, embeddings, rng)
                loss, heat, depth_loss = train_step(model, optimiser, config, *batch, rows, other)
                losses.append(float(loss))
                step += 1
                print(json.dumps({"event": "step", "step": step, "total": total, "epoch": epoch,
                                  "loss": loss, "heatmap_loss": heat, "depth_loss": depth_loss,
                                  "elapsed_s": time.perf_counter() - started}), file=log, flush=True)
            epoch_s = time.perf_counter() - epoch_started
            since_eval += steps_per_epoch
            # stop when another epoch and its validation would end past the budget, validating first
            over = (config.minutes is not None
                    and time.perf_counter() - started + epoch_s + eval_s > config.minutes * 60)
            if not (since_eval >= eval_interval or epoch == config.epochs or over):
                continue
            since_eval, eval_started = 0, time.perf_counter()
            metrics = {"epoch": epoch, "step": step, "train_loss": float(np.mean(losses)),
                       **evaluate(model, data, data.val, embeddings, depth_mean, depth_std),
                       "elapsed_s": time.perf_counter() - started}
            eval_s = time.perf_counter() - eval_started
            metrics["score"] = selection_score(metrics, config)
            metrics_file.write(json.dumps(metrics) + "\n")
            metrics_file.flush()
            print(json.dumps({"event": "eval", **metrics}), file=log, flush=True)
            if not best or metrics["score"] < best["score"]:
                best = metrics
                save_weights(model, out / "model.pt")
                (out / "metrics.json").write_text(json.dumps(best, indent=2))
            if over:
                break
    return best
