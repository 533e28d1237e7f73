"""Feature extraction speed: frames/s of the frozen encoders the policy trains on (medians).

Run: python benchmarks/bench_features.py [GRIPPER_RUN]  (the CPU; GRIPPER_RUN: a gripper encoder run
folder, by default models/demo-gripper-encoder)

A frame is both cameras: the static camera's 128 px cached image through the affordance encoder's
readout (the default l2g4, and the other readouts for comparison) and the gripper camera's 84 px image
through the gripper encoder, in batches of 256 as `FeatureEncoders.build` feeds them. Wall-clock rates
use 2 threads; frames per CPU-second (1 thread) do not depend on what else runs on the machine, so the
load average is printed with them. The last line is why the gripper encoder is frozen rather than
trained with the policy: its forward and backward pass per image, against the policy's windows.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import numpy as np
import torch

from hulc2_app.policy.encoders import BATCH, FeatureEncoders, load_encoder

ROOT = Path(__file__).resolve().parents[1]
FRAMES, REPEATS = 1024, 5


def frames_per_s(encode, size: int, clock=time.perf_counter) -> float:
    """Median frames/s (per second of `clock`) of encode on random uint8 frames of size x size, BATCH at a time."""
    images = np.random.default_rng(0).integers(0, 256, (FRAMES, size, size, 3), dtype=np.uint8)
    encode(images[:BATCH])  # warm-up: kernels chosen, memory allocated
    rates = []
    for _ in range(REPEATS):
        started = clock()
        for s in range(0, FRAMES, BATCH):
            encode(images[s:s + BATCH])
        rates.append(FRAMES / (clock() - started))
    return float(np.median(rates))


def both(static: float, gripper: float) -> float:
    """Frames/s of a frame's two images, one after the other."""
    return 1.0 / (1.0 / static + 1.0 / gripper)


def end_to_end_images_per_s(encoder) -> float:
    """GripperNet's forward + backward images per CPU-second (1 thread), as training it inside the policy needs."""
    model = encoder.model.train()
    images = torch.rand(64, 3, encoder.image_size, encoder.image_size)
    model.features(images).sum().backward()
    started = time.process_time()
    for _ in range(REPEATS):
        model.features(images).sum().backward()
    return REPEATS * len(images) / (time.process_time() - started)


def main() -> None:
    gripper = Path(sys.argv[1]) if len(sys.argv) > 1 else ROOT / "models" / "demo-gripper-encoder"
    affordance = ROOT / "models" / "demo-affordance"
    encoders = FeatureEncoders.load(affordance, gripper)
    cameras = ("static", "gripper")
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    torch.set_num_threads(2)
    wall = {c: frames_per_s(lambda x, c=c: encoders.encode_batch(c, x), encoders.size(c)) for c in cameras}
    torch.set_num_threads(1)
    cpu = {c: frames_per_s(lambda x, c=c: encoders.encode_batch(c, x), encoders.size(c), time.process_time)
           for c in cameras}
    for c in cameras:
        print(f"{c:8s} {encoders.key(c):>22}  {encoders.dim(c):4d} values  {wall[c]:6.0f} frames/s (2 threads)  "
              f"{cpu[c]:6.0f} frames per CPU-second")
    print(f"both cameras: {both(*wall.values()):.0f} frames/s (2 threads), {both(*cpu.values()):.0f} frames per "
          f"CPU-second (target >= 500 frames/s on 2 cores)")
    for readout in ("l1g4", "l2g8", "l3g4", "l4g1"):  # the static readouts the probes compared
        encoder = load_encoder(affordance, readout)
        rate = frames_per_s(encoder, encoders.size("static"), time.process_time)
        print(f"  static readout {readout}: {encoder.dim:4d} values  {rate:6.0f} frames per CPU-second")
    images = end_to_end_images_per_s(encoders.encoders["gripper"])
    print(f"gripper encoder trained end to end: {images:.0f} images per CPU-second forward + backward = "
          f"{images / 32:.0f} windows of 32 frames")


if __name__ == "__main__":
    main()
