"""Image augmentation the trainers share (the affordance model, the gripper encoder): random shifts."""

from __future__ import annotations

import numpy as np
import torch


def random_shift(image: torch.Tensor, uv: torch.Tensor, pad: int, rng: np.random.Generator
                 ) -> tuple[torch.Tensor, torch.Tensor]:
    """Shift each image by up to pad pixels (edges replicated) and its label pixel with it."""
    size = image.shape[-1]
    padded = torch.nn.functional.pad(image, (pad, pad, pad, pad), mode="replicate")
    offsets = rng.integers(0, 2 * pad + 1, size=(len(image), 2))
    out = torch.stack([padded[i, :, y:y + size, x:x + size] for i, (x, y) in enumerate(offsets)])
    shifted = uv + torch.from_numpy(pad - offsets).to(uv)
    return out, shifted.clamp(0, size - 1)
