"""Checking a trained affordance model on its validation split: `hulc2-app evaluate affordance`.

Two checks: the median pixel and depth errors (with the held-out evaluation paraphrases, as during
training), and whether language picks the object: on validation frames where two blocks are both
visible, "lift the <colour> block" must put the heatmap's argmax on that block. "On the block" is
judged from a segmentation render of the recorded state, so occlusion by the robot, the drawer or the
sliding door counts.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from hulc2_app.affordance.dataset import AffordanceData
from hulc2_app.affordance.predict import AffordancePredictor
from hulc2_app.affordance.train import evaluate
from hulc2_app.annotate.labels import static_calibration
from hulc2_app.record.reader import Recording
from hulc2_app.sim.env import PlayTableEnv
from hulc2_app.sim.scene import GROUP_LOW_POLY, GROUP_SHARED


@dataclass(frozen=True)
class LanguageCheckConfig:
    blocks: tuple[str, str] = ("red", "blue")
    template: str = "lift the {} block"
    min_visible_pixels: int = 20  # of each block in the 200x200 static image
    tolerance_px: float = 3.0  # the argmax may miss the block's silhouette by this much


class BlockSegmenter:
    """Which static-camera pixels show which block, for a recorded state (low-poly geoms, as recorded)."""

    def __init__(self, env: PlayTableEnv, blocks: tuple[str, ...]) -> None:
        self.env = env
        cam = env.config.static_camera
        self._camera = cam.name
        self._renderer = mujoco.Renderer(env.model, cam.height, cam.width)
        self._renderer.enable_segmentation_rendering()
        self._option = mujoco.MjvOption()
        self._option.geomgroup[:] = 0
        self._option.geomgroup[GROUP_SHARED] = 1
        self._option.geomgroup[GROUP_LOW_POLY] = 1
        m = env.model
        self._geom_block = np.full(m.ngeom, -1)
        for i, block in enumerate(blocks):
            self._geom_block[m.geom_bodyid == m.body(f"block_{block}").id] = i

    def masks(self, state: np.ndarray) -> np.ndarray:
        """(blocks, H, W) boolean masks of the blocks' visible pixels."""
        self.env.set_state(state)
        self._renderer.update_scene(self.env.data, camera=self._camera, scene_option=self._option)
        seg = self._renderer.render()
        ids, kinds = seg[..., 0], seg[..., 1]
        block = np.where((kinds == mujoco.mjtObj.mjOBJ_GEOM) & (ids >= 0), self._geom_block[np.clip(ids, 0, None)], -1)
        return np.stack([block == i for i in range(int(self._geom_block.max()) + 1)])

    def close(self) -> None:
        self._renderer.close()


def distance_to_mask(pixel: np.ndarray, mask: np.ndarray) -> float:
    """Pixels from (u, v) to the nearest pixel centre of the mask."""
    v, u = np.nonzero(mask)
    return float(np.min(np.hypot(u + 0.5 - pixel[0], v + 0.5 - pixel[1])))


def language_check(predictor: AffordancePredictor, recordings: dict[str, str], data: AffordanceData,
                   env: PlayTableEnv, config: LanguageCheckConfig = LanguageCheckConfig()) -> dict:
    """Share of validation frames (both blocks visible) where each block's instruction lands on it."""
    ids = data.recording_ids
    frames = sorted({(ids[r], int(f)) for r, f in zip(data.val.recording, data.val.frame, strict=True)})
    segmenter = BlockSegmenter(env, config.blocks)
    hits = {block: 0 for block in config.blocks}
    tried = 0
    try:
        for recording_id in sorted({r for r, _ in frames}):
            with Recording(recordings[recording_id]) as recording:
                calibration = static_calibration(recording)
                for _, index in (f for f in frames if f[0] == recording_id):
                    frame = recording.frame(index)
                    masks = segmenter.masks(frame["state"])
                    if masks.reshape(len(masks), -1).sum(axis=1).min() < config.min_visible_pixels:
                        continue
                    tried += 1
                    for i, block in enumerate(config.blocks):
                        pixel = predictor.predict(frame["rgb_static"], config.template.format(block), calibration).pixel
                        named, other = distance_to_mask(pixel, masks[i]), distance_to_mask(pixel, masks[1 - i])
                        hits[block] += named <= config.tolerance_px and named < other
    finally:
        segmenter.close()
    rates = {block: hits[block] / tried if tried else 0.0 for block in config.blocks}
    return {"frames": tried, "hits": hits, "rates": rates,
            "rate": sum(hits.values()) / (2 * tried) if tried else 0.0}


def validation_errors(predictor: AffordancePredictor, data: AffordanceData) -> dict:
    """Median pixel and depth errors of the checkpoint as saved, on the validation split."""
    texts = sorted(set(data.val.text))
    embeddings = dict(zip(texts, predictor.encoder.encode(texts), strict=True))
    return evaluate(predictor.model, data, data.val, embeddings, predictor.meta["depth_mean"], predictor.meta["depth_std"])
