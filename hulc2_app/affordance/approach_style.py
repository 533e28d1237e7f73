"""How play came to an instruction's interaction: the gripper command held on the way and the hand's heading.

The HULC++ paper's model-based approach brings the hand to the predicted point with the gripper open and
its heading unchanged. Our policy learnt to finish from play, where the hand comes to a button, a handle or
a block it pushes with the fingers already closed, at a heading fixed by the object (the drawer's handle
head-on, the slider's knob from the side). Handed over open and turned the wrong way, it rarely finishes
(docs/experiments.md, session 8: 4 of 32 trials against 23 of 32 with play's gripper and heading). The
affordance labels record both (annotate/labels.py), so training keeps, per training instruction, the
majority gripper command and the circular mean heading, the heading only where play's headings agree
(a grasp follows its block, so its heading varies and the hand keeps its own). An instruction gets the
style of the nearest training instruction in the sentence encoder's space, said with the match.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hulc2_app.affordance.dataset import Samples
from hulc2_app.training.run_folder import read_json, write_json

STYLES = "approach.json"  # in an affordance run folder, beside config.json (whose hash keys the encoder's features)

# rad and share: play's heading for an instruction is the object's where this share of its labels lies
# within this much of one heading (a drawer's handle: 76% within 0.2 rad of 0; a block's grasp: no heading)
YAW_WITHIN, YAW_AGREE = 0.2, 0.6
MAX_OFFSET = 0.3  # m: a style file claiming more is damaged


@dataclass(frozen=True)
class ApproachStyle:
    """How to come to the interaction: gripper +1 open / -1 closed, the heading (None: keep the hand's own)."""

    gripper: float
    yaw: float | None
    offset: tuple[float, float, float] | None  # m, from the predicted point to where the hand goes (None: default)
    labels: int  # how many labelled frames say so
    text: str  # the training instruction it was learnt for
    similarity: float = 1.0  # cosine between the instruction asked and that one

    def to_dict(self) -> dict:
        return {"gripper": self.gripper, "yaw": self.yaw, "offset": self.offset, "labels": self.labels,
                "text": self.text, "similarity": self.similarity}


def approach_styles(samples: Samples) -> dict[str, dict]:
    """Per training instruction (each wording a sample may be trained with), its style as JSON (a window's
    samples all come from the interaction it is about: annotate/labels.py window_interaction)."""
    grips: dict[str, list[float]] = defaultdict(list)
    yaws: dict[str, list[float]] = defaultdict(list)
    offsets: dict[str, list[np.ndarray]] = defaultdict(list)
    for i, wordings in enumerate(samples.paraphrases):
        for text in wordings:
            grips[text].append(float(samples.grip[i]))
            yaws[text].append(float(samples.yaw[i]))
            offsets[text].append(samples.approach[i])
    return {text: {"gripper": 1.0 if np.mean(grips[text]) >= 0 else -1.0, "yaw": common_heading(yaws[text]),
                   "offset": np.round(np.median(np.asarray(offsets[text], float), 0), 3).tolist(),
                   "labels": len(grips[text])}
            for text in sorted(grips)}


def common_heading(yaws: list[float]) -> float | None:
    """The heading most of these lie near (their circular mean there), None where they do not agree."""
    if not len(yaws):
        return None
    angles, counts = np.unique(np.round(np.asarray(yaws, float), 2), return_counts=True)  # at most 629 values
    near = np.abs(np.angle(np.exp(1j * (angles[:, None] - angles[None, :])))) <= YAW_WITHIN
    share = near @ counts / counts.sum()
    best = int(np.argmax(share))
    if share[best] < YAW_AGREE:
        return None
    chosen = near[best]
    return float(np.angle((counts[chosen] * np.exp(1j * angles[chosen])).sum()))


def write_styles(folder: str | Path, styles: Mapping[str, Mapping]) -> Path:
    """Save a run's styles (atomically) in its folder."""
    path = Path(folder) / STYLES
    write_json(path, {"styles": dict(styles)})
    return path


def read_styles(folder: str | Path) -> dict[str, dict]:
    """A run's styles; none for a run trained before styles, or whose file is unreadable or malformed (the
    agent then approaches the paper's way)."""
    value = read_json(Path(folder) / STYLES) or {}
    styles = value.get("styles") if isinstance(value, dict) else None
    if not isinstance(styles, dict):
        return {}
    return {text: style for text, style in styles.items() if isinstance(text, str) and _valid(style)}


def _valid(style: object) -> bool:
    if not isinstance(style, dict) or style.get("gripper") not in (1.0, -1.0, 1, -1):
        return False
    yaw, offset = style.get("yaw"), style.get("offset")
    return ((yaw is None or (isinstance(yaw, (int, float)) and np.isfinite(yaw)))
            and (offset is None or (isinstance(offset, list) and len(offset) == 3
                                    and all(isinstance(x, (int, float)) and abs(x) <= MAX_OFFSET for x in offset)))
            and isinstance(style.get("labels"), int))


class StyleTable:
    """The styles of a run, looked up by the nearest training instruction (embeddings L2-normalised)."""

    def __init__(self, styles: Mapping[str, Mapping], encoder) -> None:
        self.texts = list(styles)
        self.styles = [dict(styles[t]) for t in self.texts]
        self.embeddings = encoder.encode(self.texts) if self.texts else np.zeros((0, 1), np.float32)

    def nearest(self, embedding: np.ndarray) -> ApproachStyle | None:
        """The style of the training instruction nearest to this one, None if the run has none."""
        if not self.texts:
            return None
        similarity = self.embeddings @ np.asarray(embedding, np.float32).reshape(-1)
        best = int(np.argmax(similarity))
        style = self.styles[best]
        offset = style.get("offset")
        return ApproachStyle(float(style["gripper"]), None if style["yaw"] is None else float(style["yaw"]),
                             None if offset is None else tuple(float(x) for x in offset), int(style["labels"]),
                             self.texts[best], float(similarity[best]))
