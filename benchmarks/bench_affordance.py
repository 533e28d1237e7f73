"""Affordance model speed on this machine: training samples/s and batch-1 inference latency.

Run: python benchmarks/bench_affordance.py  (default model config; medians over repeated steps)
"""

from __future__ import annotations

import time

import numpy as np
import torch

from hulc2_app.affordance.model import AffordanceConfig, AffordanceNet, affordance_loss


def main() -> None:
    torch.manual_seed(0)
    for config in (AffordanceConfig(), AffordanceConfig(width=16, decoder_channels=(128, 64, 32, 16, 8))):
        model = AffordanceNet(config)
        optimiser = torch.optim.Adam(model.parameters(), lr=1e-4)
        s, batch = config.image_size, 32
        image, language = torch.rand(batch, 3, s, s), torch.randn(batch, 384)
        uv, depth = torch.rand(batch, 2) * s, torch.randn(batch)
        times = []
        for _ in range(12):
            start = time.perf_counter()
            logits, mu, log_sigma = model(image, language)
            loss, _, _ = affordance_loss(logits, mu, log_sigma, uv, depth)
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
            times.append(time.perf_counter() - start)
        train_rate = batch / float(np.median(times[2:]))
        model.eval()
        latency = []
        with torch.no_grad():
            for _ in range(30):
                start = time.perf_counter()
                model(image[:1], language[:1])
                latency.append(time.perf_counter() - start)
        params = sum(p.numel() for p in model.parameters()) / 1e6
        print(f"width {config.width}, {s}px, {params:.1f} M parameters: training {train_rate:.1f} samples/s "
              f"(batch {batch}), inference batch 1: {np.median(latency[3:]) * 1e3:.1f} ms")


if __name__ == "__main__":
    main()
