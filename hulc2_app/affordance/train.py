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
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch

from hulc2_app.affordance.counterfactual import counterfactuals
from hulc2_app.affordance.dataset import STATIC_PIXELS, AffordanceData, Samples
from hulc2_app.affordance.model import AffordanceConfig, AffordanceNet, affordance_loss, counterfactual_loss
from hulc2_app.affordance.runs import FORMAT_VERSION, save_weights


@dataclass(frozen=True)
class TrainConfig:
    epochs: int = 30
    minutes: float | None = None  # wall-clock budget: no epoch starts that would end past it
    batch_size: int = 32
    lr: float = 1e-4
    data_fraction: float = 1.0
    val_fraction: float = 0.2
    shift_pad: int = 8  # random-shift augmentation: pad by this many pixels, crop back at random
    counterfactual_weight: float = 0.1  # 0 turns the counterfactual loss off (counterfactual.py)
    target_pixel_error: float = 8.0  # REFERENCE.md's targets, which scale the two errors in selection_score
    target_depth_error_m: float = 0.03
    seed: int = 0
    model: AffordanceConfig = field(default_factory=AffordanceConfig)


def _batch(data: AffordanceData, samples: Samples, index: np.ndarray, texts: list[str],
           embeddings: dict[str, np.ndarray], depth_mean: float, depth_std: float,
           rng: np.random.Generator | None = None, shift_pad: int = 0) -> tuple[torch.Tensor, ...]:
    scale = data.image_size / STATIC_PIXELS
    image = torch.from_numpy(data.images(samples, index)).permute(0, 3, 1, 2).float() / 255.0
    language = torch.from_numpy(np.stack([embeddings[t] for t in texts]))
    uv = torch.from_numpy(samples.uv[index] * scale)
    if rng is not None and shift_pad > 0:
        image, uv = random_shift(image, uv, shift_pad, rng)
    depth = torch.from_numpy((samples.depth[index] - depth_mean) / depth_std)
    return image, language, uv, depth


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
        image, language, _, _ = _batch(data, samples, index, [samples.text[i] for i in index], embeddings,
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
    """Every instruction training and validation use, with the counterfactual ones."""
    train = {t for options in data.train.paraphrases for t in options}
    return sorted(train | set(data.val.text) | {c for t in train for c in counterfactuals(t)})


def _pick(options: tuple[str, ...], rng: np.random.Generator) -> str:
    return options[rng.integers(len(options))] if len(options) > 1 else options[0]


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
               language: torch.Tensor, uv: torch.Tensor, depth: torch.Tensor, rows: np.ndarray,
               other_language: torch.Tensor) -> tuple[float, float, float]:
    """One optimiser step: the affordance loss, plus the counterfactual loss on `rows` (the samples that
    have a counterfactual instruction, embedded in other_language). Returns (loss, heatmap, depth) losses."""
    features = model.encode(image)  # shared by the instruction and its counterfactual
    logits, mu, log_sigma = model.decode(features, language)
    loss, heat, depth_loss = affordance_loss(logits, mu, log_sigma, uv, depth)
    if config.counterfactual_weight > 0 and len(rows):
        other_logits = model.decode([f[rows] for f in features], other_language)[0]
        loss = loss + config.counterfactual_weight * counterfactual_loss(logits[rows], other_logits, uv[rows])
    optimiser.zero_grad()
    loss.backward()
    optimiser.step()
    return float(loss), float(heat), float(depth_loss)


def selection_score(metrics: dict, config: TrainConfig) -> float:
    """Pixel and depth errors relative to their targets, summed (lower is better; 2.0 = both on target)."""
    return (metrics["val_pixel_error"] / config.target_pixel_error
            + metrics["val_depth_error_m"] / config.target_depth_error_m)


def train(data: AffordanceData, embeddings: dict[str, np.ndarray], out: str | Path, config: TrainConfig,
          language_model: str, log=sys.stdout) -> dict:
    """Train, evaluating each epoch; the model with the best selection_score is kept."""
    torch.manual_seed(config.seed)
    rng = np.random.default_rng(config.seed)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    model = AffordanceNet(config.model)
    optimiser = torch.optim.Adam(model.parameters(), lr=config.lr)
    depth_mean = float(np.mean(data.train.depth))
    depth_std = float(np.std(data.train.depth) + 1e-3)
    meta = {"format_version": FORMAT_VERSION, "kind": "affordance", "language_model": language_model,
            "depth_mean": depth_mean, "depth_std": depth_std, "train": asdict(config),
            "model": config.model.to_dict(), "train_samples": len(data.train), "val_samples": len(data.val)}
    (out / "config.json").write_text(json.dumps(meta, indent=2))
    best: dict = {}
    history: list[dict] = []
    started = time.perf_counter()
    steps_per_epoch = max(1, len(data.train) // config.batch_size)
    total = config.epochs * steps_per_epoch
    step = 0
    with open(out / "metrics.jsonl", "w") as metrics_file:
        for epoch in range(1, config.epochs + 1):
            order = rng.permutation(len(data.train))
            losses = []
            for b in range(steps_per_epoch):
                index = order[b * config.batch_size:(b + 1) * config.batch_size]
                texts = [_pick(data.train.paraphrases[i], rng) for i in index]
                image, language, uv, depth = _batch(data, data.train, index, texts, embeddings, depth_mean, depth_std,
                                                    rng, config.shift_pad)
                rows, other = _counterfactual_batch(texts, embeddings, rng)
                loss, heat, depth_loss = train_step(model, optimiser, config, image, language, uv, depth, rows, other)
                losses.append(float(loss))
                step += 1
                elapsed = time.perf_counter() - started
                print(json.dumps({"event": "step", "step": step, "total": total, "epoch": epoch,
                                  "loss": loss, "heatmap_loss": heat, "depth_loss": depth_loss,
                                  "elapsed_s": elapsed}), file=log, flush=True)
            metrics = {"epoch": epoch, "step": step, "train_loss": float(np.mean(losses)),
                       "elapsed_s": time.perf_counter() - started,
                       **evaluate(model, data, data.val, embeddings, depth_mean, depth_std)}
            metrics["score"] = selection_score(metrics, config)
            metrics_file.write(json.dumps(metrics) + "\n")
            metrics_file.flush()
            print(json.dumps({"event": "eval", **metrics}), file=log, flush=True)
            if not best or metrics["score"] < best["score"]:
                best = metrics
                save_weights(model, out / "model.pt")
                (out / "metrics.json").write_text(json.dumps(best, indent=2))
            epoch_s = metrics["elapsed_s"] - (history[-1]["elapsed_s"] if history else 0.0)
            history.append(metrics)
            if config.minutes is not None and metrics["elapsed_s"] + epoch_s > config.minutes * 60:
                break  # the next epoch would end past the budget
    return best
