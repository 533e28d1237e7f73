"""Affordance training samples: labelled static frames (from the dataset cache), instruction embeddings,
label pixel and depth. Split by time: windows starting in the last part of each recording validate.

Validation samples use the task's held-out evaluation paraphrase, so the reported errors are for
instructions the model never saw. A training window worded from the catalog may be trained with any
of its task's training paraphrases.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from hulc2_app.annotate.labels import LabelSet
from hulc2_app.annotate.store import AnnotationStore
from hulc2_app.record.cache import CacheConfig, CachedRecording, build_cache

if TYPE_CHECKING:  # the renderer's imports (MuJoCo) only where arm-away renders are made
    from hulc2_app.affordance.arm_away import ArmAwayImages


@dataclass
class Samples:
    """Indices into cached recordings, with targets and the text of each sample."""

    recording: np.ndarray  # index into caches
    frame: np.ndarray
    uv: np.ndarray  # label pixel in the 200x200 static image (preprocess.STATIC_PIXELS)
    depth: np.ndarray  # metres
    text: list[str]
    window: np.ndarray
    paraphrases: list[tuple[str, ...]]  # training may use any of these for the sample (text among them)
    grip: np.ndarray  # the gripper command on the way to the labelled interaction (+1 open, -1 closed)
    yaw: np.ndarray  # the hand's heading at it (rad)
    approach: np.ndarray  # (N, 3) m: the hand a few frames before it, relative to the labelled point
    world: np.ndarray  # (N, 3) m: the labelled point

    def __len__(self) -> int:
        return len(self.frame)

    def subset(self, index: np.ndarray) -> Samples:
        return Samples(self.recording[index], self.frame[index], self.uv[index], self.depth[index],
                       [self.text[i] for i in index], self.window[index], [self.paraphrases[i] for i in index],
                       self.grip[index], self.yaw[index], self.approach[index], self.world[index])


@dataclass
class AffordanceData:
    caches: list[CachedRecording]
    recording_ids: list[str]  # of the caches, in order (Samples.recording indexes both)
    train: Samples
    val: Samples
    image_size: int
    arm_away: ArmAwayImages | None = None  # the training samples re-rendered with the arm elsewhere

    def images(self, samples: Samples, index: np.ndarray, away: np.ndarray | None = None) -> np.ndarray:
        """(len(index), S, S, 3) uint8 static frames, gathered from the memmaps; rows where `away` is True show
        the training sample's arm-away render instead (arm_away.py)."""
        out = np.empty((len(index), self.image_size, self.image_size, 3), np.uint8)
        for row, i in enumerate(index):
            if away is not None and away[row]:
                out[row] = self.arm_away.images[self.arm_away.row[i]]
            else:
                out[row] = self.caches[samples.recording[i]]["rgb_static"][samples.frame[i]]
        return out


def load_data(labels: LabelSet, store: AnnotationStore, cache_root: str | Path, image_size: int,
              val_fraction: float = 0.2, data_fraction: float = 1.0, seed: int = 0) -> AffordanceData:
    """Samples of every labelled frame, split by time per recording; data_fraction thins training windows.

    val_fraction 1 puts every frame in validation: recordings the model never saw, to measure it on.
    """
    from hulc2_app.tasks.catalog import TASKS, training_wordings

    if len(labels) == 0:
        raise ValueError("no affordance labels: annotate recordings (`annotate auto`) and run `labels extract`")
    recordings = store.recordings()
    ids = sorted(set(labels.recording_id))
    caches = [build_cache(recordings[r]["path"], cache_root, CacheConfig(static_size=image_size)) for r in ids]
    frames_of = {r: recordings[r]["frames"] for r in ids}
    starts = {w.id: w.start_frame for w in store.windows()}
    rec = np.array([ids.index(r) for r in labels.recording_id])
    window = np.array(labels.window_id)
    is_val = np.array([starts.get(w, 0) >= (1 - val_fraction) * frames_of[r]
                       for w, r in zip(labels.window_id, labels.recording_id, strict=True)])
    texts, paraphrases = [], []
    for text, task, val in zip(labels.text, labels.task, is_val, strict=True):
        texts.append(TASKS[task].eval[0] if val and task in TASKS else text)
        # a window worded from the catalog may be worded by any of its task's training paraphrases, drawn anew for
        # every sample of every epoch (train.py): catalog.training_wordings, as for the policy
        paraphrases.append((training_wordings(task, text) or (text,)) if not val else (texts[-1],))
    everything = Samples(rec, np.array(labels.frame), np.array(labels.static_uv, np.float32).reshape(-1, 2),
                         np.array(labels.static_depth, np.float32), texts, window, paraphrases,
                         np.array(labels.grip, np.float32), np.array(labels.yaw, np.float32),
                         np.array(labels.approach, np.float32).reshape(-1, 3),
                         np.array(labels.world, np.float64).reshape(-1, 3))
    train_idx = np.flatnonzero(~is_val)
    if data_fraction < 1.0:
        rng = np.random.default_rng(seed)
        train_windows = np.unique(window[train_idx])
        keep = rng.choice(train_windows, size=max(1, int(round(data_fraction * len(train_windows)))), replace=False)
        train_idx = train_idx[np.isin(window[train_idx], keep)]
    val_idx = np.flatnonzero(is_val)
    if len(val_idx) == 0 or (len(train_idx) == 0 and val_fraction < 1):
        raise ValueError("need labelled windows in both the first and the last part of the recordings; record more")
    return AffordanceData(caches, ids, everything.subset(train_idx), everything.subset(val_idx), image_size)
