"""The affordance model's one way in and out, for training, evaluation and live prediction alike.

In: static-camera frames at any size, resized as the training cache resizes them (Pillow bilinear,
antialiased when shrinking: record.cache.resize_image), so a live 200 px frame reaches the model exactly
as its cached copy did in training. Out: the heatmap's argmax cell, as a pixel of the 200x200 static
image, the same cell the pixel depth head reads the depth at (AffordanceNet.decode).
"""

from __future__ import annotations

import numpy as np
import torch

from hulc2_app.record.cache import resize_image

STATIC_PIXELS = 200  # labels and predictions are pixels of the 200x200 static image


def preprocess(rgb: np.ndarray, size: int) -> torch.Tensor:
    """uint8 frames (H, W, 3) or (N, H, W, 3) at any size -> the model's input, (N, 3, size, size) floats in
    [0, 1]; the ImageNet normalisation is the model's first step (AffordanceNet.encode), after any colour
    swap, which works on these values."""
    frames = rgb[None] if rgb.ndim == 3 else rgb
    if frames.shape[1:3] != (size, size):
        frames = np.stack([resize_image(np.ascontiguousarray(frame), size) for frame in frames])
    # a copy: the frames may be a read-only memmap (the cache) or an observation the sim thread replaces
    return torch.from_numpy(np.array(frames)).permute(0, 3, 1, 2).float() / 255.0


def to_model_pixels(uv: np.ndarray, size: int) -> np.ndarray:
    """Pixels (u, v) of the 200x200 static image -> the same places in the model's size x size image."""
    return uv * (size / STATIC_PIXELS)


def decode_pixel(logits: torch.Tensor) -> np.ndarray:
    """(N, S, S) heatmap logits -> (N, 2) pixels (u, v) of the 200x200 static image: the centre of each
    heatmap's argmax cell."""
    width = logits.shape[-1]
    flat = logits.flatten(1).argmax(dim=1)
    scale = STATIC_PIXELS / width
    return torch.stack([flat % width, flat // width], dim=1).float().cpu().numpy() * scale + scale / 2
