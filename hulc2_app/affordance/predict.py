"""Using a trained affordance model: heatmap, pixel, depth +- sigma and the 3D point for an instruction."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch.nn import functional as F

from hulc2_app.affordance.approach_style import ApproachStyle, StyleTable, read_styles
from hulc2_app.affordance.preprocess import STATIC_PIXELS, decode_pixel, preprocess
from hulc2_app.affordance.runs import build_model, read_config
from hulc2_app.language import clean_instruction
from hulc2_app.sim.cameras import CameraCalibration
from hulc2_app.training.checkpoint import load_weights
from hulc2_app.training.device import choose_device

# a heatmap whose highest cell holds less than this share (40x a uniform 200x200 one) points nowhere: a model
# trained for an epoch on one recording gives 0.01%, the demo checkpoint about 20%
FLAT_PEAK = 1e-3


@dataclass
class Prediction:
    heatmap: np.ndarray  # (200, 200) probabilities summing to 1 (the logits upsampled, for showing)
    pixel: np.ndarray  # (u, v) in the 200x200 static image: the centre of the model's argmax cell
    depth: float  # metres along the static camera's axis
    sigma: float
    world: np.ndarray  # deprojected 3D point
    style: ApproachStyle | None = None  # how play came to such an interaction (None: the run has no styles)

    def to_dict(self) -> dict:
        return {"pixel": self.pixel.tolist(), "depth": self.depth, "sigma": self.sigma, "world": self.world.tolist(),
                "style": self.style.to_dict() if self.style else None}

    @property
    def peak(self) -> float:
        """The heatmap's highest cell: the share of the model's belief on its argmax."""
        return float(self.heatmap.max())

    def flat_warning(self) -> str | None:
        """A sentence for the user when the heatmap is nearly flat (the model points nowhere), else None."""
        if self.peak >= FLAT_PEAK:
            return None
        return (f"the heatmap is nearly flat (peak {100 * self.peak:.3f}%): this model has not learnt where this "
                "instruction points; choose a better-trained run in the Train tab")


class AffordancePredictor:
    """A checkpoint from `train affordance`, with its sentence encoder, on a device (training/device.py:
    "auto" is CUDA when present)."""

    def __init__(self, checkpoint: str | Path, encoder=None, device: str = "auto") -> None:
        folder = Path(checkpoint)
        if folder.is_file():
            folder = folder.parent
        meta = read_config(folder)
        self.folder = folder
        self.meta = meta
        self.model = build_model(meta, folder)
        load_weights(self.model, folder / "model.pt")  # CheckpointError says what is wrong with the file
        self.device = choose_device(device)
        self.model.to(self.device).eval()
        if encoder is None:
            from hulc2_app.language import shared_encoder

            encoder = shared_encoder(meta["language_model"])
        self.encoder = encoder
        self.styles = StyleTable(read_styles(folder), encoder)

    @torch.no_grad()
    def predict(self, rgb_static: np.ndarray, text: str, calibration: CameraCalibration) -> Prediction:
        """Where in the 200x200 static image the instruction's object is, how deep, and in 3D; the frame
        goes in as training saw it (preprocess.py)."""
        text = clean_instruction(text)
        image = preprocess(np.asarray(rgb_static), self.model.config.image_size).to(self.device)
        language = torch.from_numpy(self.encoder.encode([text])).to(self.device)
        logits, mu, log_sigma = self.model(image, language)  # the pixel depth head reads it at the argmax
        heat = F.interpolate(logits[:, None], size=(STATIC_PIXELS, STATIC_PIXELS), mode="bilinear",
                             align_corners=False)[0, 0]
        heat = torch.softmax(heat.flatten(), 0).reshape(STATIC_PIXELS, STATIC_PIXELS).cpu().numpy()
        pixel = decode_pixel(logits)[0].astype(float)
        depth = float(mu[0]) * self.meta["depth_std"] + self.meta["depth_mean"]
        sigma = float(torch.exp(log_sigma[0])) * self.meta["depth_std"]
        world = calibration.deproject(pixel[0], pixel[1], depth)
        return Prediction(heat, pixel, depth, sigma, np.asarray(world), self.styles.nearest(language[0].cpu().numpy()))
