"""Using a trained affordance model: heatmap, pixel, depth +- sigma and the 3D point for an instruction."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch.nn import functional as F

from hulc2_app.affordance.dataset import STATIC_PIXELS
from hulc2_app.affordance.runs import CheckpointError, build_model, load_weights, read_config
from hulc2_app.language import clean_instruction
from hulc2_app.sim.cameras import CameraCalibration

__all__ = ["AffordancePredictor", "CheckpointError", "Prediction"]  # CheckpointError: what building one raises


@dataclass
class Prediction:
    heatmap: np.ndarray  # (200, 200) probabilities summing to 1
    pixel: np.ndarray  # (u, v) in the 200x200 static image
    depth: float  # metres along the static camera's axis
    sigma: float
    world: np.ndarray  # deprojected 3D point

    def to_dict(self) -> dict:
        return {"pixel": self.pixel.tolist(), "depth": self.depth, "sigma": self.sigma, "world": self.world.tolist()}


class AffordancePredictor:
    """A checkpoint from `train affordance`, with its sentence encoder."""

    def __init__(self, checkpoint: str | Path, encoder=None) -> None:
        folder = Path(checkpoint)
        if folder.is_file():
            folder = folder.parent
        meta = read_config(folder)
        self.folder = folder
        self.meta = meta
        self.model = build_model(meta, folder)
        load_weights(self.model, folder / "model.pt")  # CheckpointError says what is wrong with the file
        self.model.eval()
        if encoder is None:
            from hulc2_app.language import SentenceEncoder

            encoder = SentenceEncoder(meta["language_model"])
        self.encoder = encoder

    @torch.no_grad()
    def predict(self, rgb_static: np.ndarray, text: str, calibration: CameraCalibration) -> Prediction:
        """Where in the 200x200 static image the instruction's object is, how deep, and in 3D."""
        text = clean_instruction(text)
        size = self.model.config.image_size
        image = torch.from_numpy(np.array(rgb_static)).permute(2, 0, 1)[None].float() / 255.0
        image = F.interpolate(image, size=(size, size), mode="bilinear", align_corners=False)
        language = torch.from_numpy(self.encoder.encode([text]))
        logits, mu, log_sigma = self.model(image, language)  # the pixel depth head reads it at the argmax
        heat = F.interpolate(logits[:, None], size=(STATIC_PIXELS, STATIC_PIXELS), mode="bilinear",
                             align_corners=False)[0, 0]
        heat = torch.softmax(heat.flatten(), 0).reshape(STATIC_PIXELS, STATIC_PIXELS).numpy()
        v, u = np.unravel_index(int(np.argmax(heat)), heat.shape)
        pixel = np.array([u + 0.5, v + 0.5])
        depth = float(mu[0]) * self.meta["depth_std"] + self.meta["depth_mean"]
        sigma = float(torch.exp(log_sigma[0])) * self.meta["depth_std"]
        world = calibration.deproject(pixel[0], pixel[1], depth)
        return Prediction(heat, pixel, depth, sigma, np.asarray(world))
