"""Training the affordance model: `hulc2-app train affordance`.

Each run writes models/<run>/: config.json (model, training settings, seed, depth normalisation,
language model, format version), model.pt (the best state_dict by validation pixel error, loadable
with torch.load(weights_only=True)), metrics.jsonl (one line per evaluation, for the Train tab's plots)
and metrics.json (the best evaluation). Progress goes to stdout as JSON lines.
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch

from hulc2_app.affordance.dataset import STATIC_PIXELS, AffordanceData, Samples
from hulc2_app.affordance.model import AffordanceConfig, AffordanceNet, affordance_loss

FORMAT_VERSION = 1


@dataclass(frozen=True)
class TrainConfig:
    epochs: int = 30
    minutes: float | None = None  # wall-clock budget; stops after the epoch that crosses it
    batch_size: int = 32
    lr: float = 1e-4
    data_fraction: float = 1.0
    val_fraction: float = 0.2
    shift_pad: int = 8  # random-shift augmentation: pad by this many pixels, crop back at random
    seed: int = 0
    model: AffordanceConfig = field(default_factory=AffordanceConfig)


def _batch(data: AffordanceData, samples: Samples, index: np.ndarray, embeddings: dict[str, np.ndarray],
           depth_mean: float, depth_std: float, rng: np.random.Generator | None = None,
           shift_pad: int = 0) -> tuple[torch.Tensor, ...]:
    scale = data.image_size / STATIC_PIXELS
    image = torch.from_numpy(data.images(samples, index)).permute(0, 3, 1, 2).float() / 255.0
    language = torch.from_numpy(np.stack([embeddings[samples.text[i]] for i in index]))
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
        image, language, _, _ = _batch(data, samples, index, embeddings, depth_mean, depth_std)
        logits, mu, _ = model(image, language)
        flat = logits.flatten(1).argmax(dim=1)
        w = logits.shape[-1]
        pred = torch.stack([flat % w, flat // w], dim=1).float().numpy() * scale + scale / 2
        pixel_errors.append(np.linalg.norm(pred - samples.uv[index], axis=1))
        depth_errors.append(np.abs(mu.numpy() * depth_std + depth_mean - samples.depth[index]))
    model.train()
    return {"val_pixel_error": float(np.median(np.concatenate(pixel_errors))),
            "val_depth_error_m": float(np.median(np.concatenate(depth_errors)))}


def train(data: AffordanceData, embeddings: dict[str, np.ndarray], out: str | Path, config: TrainConfig,
          language_model: str, log=sys.stdout) -> dict:
    """Train, evaluating each epoch; the best model by validation pixel error is kept."""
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
                image, language, uv, depth = _batch(data, data.train, index, embeddings, depth_mean, depth_std,
                                                    rng, config.shift_pad)
                logits, mu, log_sigma = model(image, language)
                loss, heat, depth_loss = affordance_loss(logits, mu, log_sigma, uv, depth)
                optimiser.zero_grad()
                loss.backward()
                optimiser.step()
                losses.append(float(loss))
                step += 1
                elapsed = time.perf_counter() - started
                print(json.dumps({"event": "step", "step": step, "total": total, "epoch": epoch,
                                  "loss": float(loss), "heatmap_loss": float(heat), "depth_loss": float(depth_loss),
                                  "elapsed_s": elapsed}), file=log, flush=True)
            metrics = {"epoch": epoch, "step": step, "train_loss": float(np.mean(losses)),
                       "elapsed_s": time.perf_counter() - started,
                       **evaluate(model, data, data.val, embeddings, depth_mean, depth_std)}
            metrics_file.write(json.dumps(metrics) + "\n")
            metrics_file.flush()
            print(json.dumps({"event": "eval", **metrics}), file=log, flush=True)
            if not best or metrics["val_pixel_error"] < best["val_pixel_error"]:
                best = metrics
                torch.save(model.state_dict(), out / "model.pt")
                (out / "metrics.json").write_text(json.dumps(best, indent=2))
            if config.minutes is not None and metrics["elapsed_s"] > config.minutes * 60:
                break
    return best
