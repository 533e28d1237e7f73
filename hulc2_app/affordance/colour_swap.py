"""Colour swap: the scene's red objects shown blue and its blue ones red, with the instruction's "red"
and "blue" exchanged, for the same label pixel.

Play labels come from what the robot did next, so a model can find the target from where the arm
is heading and learn little about the colour words; and at 1% annotation each colour word has only
a few dozen windows. Exchanging the colours of the image and of the sentence together keeps the
label right and doubles the examples of each colour word, with the arm unchanged: only the colour
can tell the model which way the sentence points.

Only strongly coloured pixels of the red or the blue hue change (the blocks, buttons and lamps, lit
or shaded): the table, the furniture, the robot and the pink and green objects stay as they are, so
swapped images look like the scene. Each changed pixel goes through one linear map that sends the
red material's colour to the blue's and back (rendered colour is material times light, so shading
survives it).
"""

from __future__ import annotations

import math
import re
import xml.etree.ElementTree as ET
from functools import cache

import numpy as np
import torch

from hulc2_app.sim.scene import TABLE_XML

SWAPPED = {"red": "blue", "blue": "red"}
MIN_SATURATION = 0.6  # red and blue are ~0.87; pink 0.53, the table's wood 0.44
HUE_TOLERANCE_DEG = 20.0  # red and pink are 38 degrees apart
_WORDS = re.compile(r"\b(red|blue)\b")


def colour_swapped(text: str) -> str:
    """The instruction for the colour-swapped image: every "red" and "blue" exchanged."""
    return _WORDS.sub(lambda m: SWAPPED[m.group(1)], text)


@cache
def _materials() -> dict[str, np.ndarray]:
    return {m.get("name"): np.array(m.get("rgba").split()[:3], float)
            for m in ET.parse(TABLE_XML).getroot().iter("material") if m.get("rgba")}


@cache
def swap_matrix() -> np.ndarray:
    """3x3 RGB map: the red material -> the blue one, blue -> red, white -> white (an involution)."""
    rgb = _materials()
    white = np.ones(3)
    source = np.column_stack([rgb["red"], rgb["blue"], white])
    return np.column_stack([rgb["blue"], rgb["red"], white]) @ np.linalg.inv(source)


def _hue(rgb: torch.Tensor) -> torch.Tensor:
    """Hue in radians of (..., 3, ...) colours along dim -3 (opponent-colour angle)."""
    r, g, b = rgb.unbind(dim=-3)
    return torch.atan2(math.sqrt(3.0) / 2.0 * (g - b), r - (g + b) / 2.0)


def swap_mask(image: torch.Tensor) -> torch.Tensor:
    """(N, H, W) pixels of (N, 3, H, W) images in [0, 1] that show the red or the blue hue, saturated."""
    high, low = image.amax(dim=1), image.amin(dim=1)
    saturated = (high - low) > MIN_SATURATION * high.clamp_min(1e-6)
    hue = _hue(image)
    rgb = _materials()
    near = torch.zeros_like(saturated)
    for name in SWAPPED:
        target = float(_hue(torch.from_numpy(rgb[name]).view(3, 1, 1))[0, 0])
        distance = torch.remainder(hue - target + math.pi, 2 * math.pi) - math.pi
        near |= distance.abs() < math.radians(HUE_TOLERANCE_DEG)
    return saturated & near


def swap_colours(image: torch.Tensor) -> torch.Tensor:
    """(N, 3, H, W) images in [0, 1] with their red and blue objects' colours exchanged."""
    swapped = torch.einsum("ij,njhw->nihw", torch.from_numpy(swap_matrix()).to(image), image).clamp(0.0, 1.0)
    return torch.where(swap_mask(image)[:, None], swapped, image)
