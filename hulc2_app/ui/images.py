"""What the tabs draw: cross-hair markers and heatmap overlays on camera images, enlarged and captioned views
side by side, and status dots and code-styled names in their text."""

from __future__ import annotations

import numpy as np

from hulc2_app.untrusted import markdown_text

LABEL_COLOR = (255, 230, 0)  # yellow: a recorded label
PREDICTION_COLOR = (0, 255, 255)  # cyan: the model's argmax
RED, GREEN, ORANGE, GREY, BLUE = "#e03131", "#2f9e44", "#f08c00", "#868e96", "#1c7ed6"  # status dots
# A dark-to-bright colour ramp (black, purple, red, orange, yellow), sampled by np.interp.
_RAMP = np.array([[0, 0, 0], [90, 20, 140], [220, 40, 60], [250, 150, 20], [255, 250, 150]], float)


def mark(image: np.ndarray, uv: np.ndarray, radius: int = 4, color: tuple[int, int, int] = LABEL_COLOR) -> np.ndarray:
    """A copy of the image with a cross-hair at pixel uv (nothing if uv is NaN or outside)."""
    if not np.all(np.isfinite(uv)):
        return image
    u, v = int(uv[0]), int(uv[1])
    h, w = image.shape[:2]
    if not (0 <= u < w and 0 <= v < h):
        return image
    out = image.copy()
    out[max(v - radius, 0):v + radius + 1, u] = color
    out[v, max(u - radius, 0):u + radius + 1] = color
    return out


def heat_overlay(image: np.ndarray, heat: np.ndarray, decades: float = 3.0, strength: float = 0.75) -> np.ndarray:
    """The image with a heatmap of probabilities (same height and width) blended over it, on a log
    scale down to 10**-decades of its peak (a softmax is too peaked to see linearly); a flat heatmap
    (an untrained model) leaves the image as it is."""
    high = float(heat.max())
    if high <= 0 or float(heat.min()) >= high * (1 - 1e-6):
        return image
    level = np.clip(1.0 + np.log10(np.maximum(heat, high * 1e-12) / high) / decades, 0.0, 1.0)
    stops = np.linspace(0.0, 1.0, len(_RAMP))
    color = np.stack([np.interp(level, stops, _RAMP[:, c]) for c in range(3)], axis=-1)
    alpha = strength * level[..., None]
    return (image * (1 - alpha) + color * alpha).astype(np.uint8)


def enlarge(image: np.ndarray, factor: int) -> np.ndarray:
    """The image `factor` times wider and higher, each pixel a block (nearest neighbour): a heatmap's cells and a
    marker's pixels stay sharp instead of being smoothed away."""
    return np.repeat(np.repeat(image, factor, axis=0), factor, axis=1)


def captioned(image: np.ndarray, caption: str, height: int = 36) -> np.ndarray:
    """The image under a white strip with the caption in it (cut with "..." where it does not fit)."""
    from PIL import Image, ImageDraw, ImageFont

    font = ImageFont.load_default(size=int(height * 0.55))
    width = image.shape[1]
    text = caption
    while text and font.getlength(text) > width - 12:
        text = text[:-1]
    if text != caption:
        text = text[:-3].rstrip() + "..."
    strip = Image.new("RGB", (width, height), "white")
    ImageDraw.Draw(strip).text((6, height / 2), text, fill="black", font=font, anchor="lm")
    return np.concatenate([np.asarray(strip), image[..., :3]], axis=0)


def side_by_side(images: list[np.ndarray], gap: int = 8) -> np.ndarray:
    """Images of one height in a row, white gaps between them."""
    height = images[0].shape[0]
    spacer = np.full((height, gap, 3), 255, np.uint8)
    row: list[np.ndarray] = []
    for image in images:
        row += [spacer, image] if row else [image]
    return np.concatenate(row, axis=1)


def dot(color: str) -> str:
    """A filled circle drawn by CSS, for markdown: a status mark (recording, success, warning) that shows in
    any browser, where an emoji needs an emoji font and is drawn as an empty box without one."""
    return (f'<span class="status-dot" style="display:inline-block;width:0.7em;height:0.7em;border-radius:50%;'
            f'background:{color}"></span>')


def code(value: object) -> str:
    """A name from outside the app (a file, a run folder, a skill call) in code style, for markdown: escaped by
    markdown_text inside an HTML code element, since a markdown code span shows backslash escapes as they are and
    viser's server still inlines an image written inside one."""
    return f"<code>{markdown_text(value)}</code>"
