"""Affordance model speed on this machine: training samples/s and batch-1 inference latency.

Run: python benchmarks/bench_affordance.py  (the default width 16 and width 32; medians)

Training steps are train.train_step as `train affordance` runs it (one process, on the device it
would choose), half the batch with a recoloured instruction (the share in auto-annotated play), after
colour-swapping half the images (the default). Inference is AffordancePredictor.predict on a 200x200
frame: preprocess (the cache's resize), model, heatmap softmax at 200 px, deprojection.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from hulc2_app.affordance.colour_swap import swap_colours
from hulc2_app.affordance.config import AffordanceConfig, TrainConfig
from hulc2_app.affordance.model import AffordanceNet
from hulc2_app.affordance.predict import AffordancePredictor
from hulc2_app.affordance.runs import FORMAT_VERSION
from hulc2_app.affordance.train import TrainingPass, train_step
from hulc2_app.language import DEFAULT_MODEL, SentenceEncoder
from hulc2_app.sim.cameras import CameraCalibration
from hulc2_app.training.checkpoint import save_weights
from hulc2_app.training.device import choose_device

BATCH = 32


def _save(model: AffordanceNet, folder: Path) -> None:
    import json

    meta = {"format_version": FORMAT_VERSION, "kind": "affordance", "language_model": DEFAULT_MODEL,
            "depth_mean": 1.0, "depth_std": 0.2, "model": model.config.to_dict(), "train": {}}
    (folder / "config.json").write_text(json.dumps(meta))
    save_weights(model, folder / "model.pt")


def main() -> None:
    torch.manual_seed(0)
    encoder = SentenceEncoder(DEFAULT_MODEL)
    calibration = CameraCalibration("static", 200, 200, 40.0, np.eye(4))
    frame = np.random.default_rng(0).integers(0, 255, (200, 200, 3), dtype=np.uint8)
    device = choose_device()
    for width in (16, 32):
        config = AffordanceConfig(width=width)
        model = AffordanceNet(config).to(device)
        step_model = TrainingPass(model)
        optimiser = torch.optim.Adam(model.parameters(), lr=1e-4)
        s = config.image_size
        image, language = torch.rand(BATCH, 3, s, s, device=device), torch.randn(BATCH, 384, device=device)
        uv, depth = torch.rand(BATCH, 2, device=device) * s, torch.randn(BATCH, device=device)
        rows, other = np.arange(0, BATCH, 2), torch.randn(BATCH // 2, 384, device=device)
        times = []
        for _ in range(12):
            start = time.perf_counter()
            image[::2] = swap_colours(image[::2])
            train_step(step_model, optimiser, TrainConfig(model=config), image, language, uv, depth, uv, rows, other)
            times.append(time.perf_counter() - start)
        train_rate = BATCH / float(np.median(times[2:]))
        with tempfile.TemporaryDirectory() as folder:
            _save(model, Path(folder))
            predictor = AffordancePredictor(folder, encoder=encoder)
            latency = []
            for _ in range(30):
                start = time.perf_counter()
                predictor.predict(frame, "lift the red block", calibration)
                latency.append(time.perf_counter() - start)
        params = sum(p.numel() for p in model.parameters()) / 1e6
        print(f"{device}: width {config.width}, {s}px, {params:.1f} M parameters: training {train_rate:.1f} samples/s "
              f"(batch {BATCH}), predict() batch 1: {np.median(latency[3:]) * 1e3:.1f} ms")


if __name__ == "__main__":
    main()
