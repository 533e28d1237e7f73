"""The window sampler: training windows as frame rows of PolicyData, drawn vectorised (numpy, a seeded rng).

Two kinds, as the paper's multi-context imitation: language windows, a sub-window of sampled length inside
an annotated window with one of its wordings as the goal; and goal-image windows over all of the training
play (annotated or not), whose goal is their own last frame. Lengths are drawn in [low, high] and clipped
to the room there is. A batch is padded to `high` frames by repeating the last frame with a hold action
(no arm motion, the same gripper command) and a mask that says which frames are real.

Half of the language windows (end_share) end where their annotation ends: annotated windows end the moment
their task is done, so that is the interaction a policy must finish after a handover, and a start drawn
uniformly would reach the last frame of a 64-frame window only once in ~40 draws (of a 150-frame one, once
in ~130). The rest start uniformly inside the window (the approach and the middle of the task).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hulc2_app.policy.data import PolicyData, Split

GOAL_IMAGE = -1  # WindowBatch.text of a window whose goal is its last frame


@dataclass(frozen=True)
class WindowBatch:
    """Windows as first rows, lengths and text indices (GOAL_IMAGE: the goal is the last frame)."""

    start: np.ndarray
    length: np.ndarray
    text: np.ndarray

    def __len__(self) -> int:
        return len(self.start)

    def to_array(self) -> np.ndarray:
        """(B, 3) int64, to broadcast from rank 0 (training/distributed.py Runtime.shared)."""
        return np.stack([self.start, self.length, self.text], 1).astype(np.int64)

    @classmethod
    def from_array(cls, array: np.ndarray) -> WindowBatch:
        return cls(array[:, 0], array[:, 1], array[:, 2])

    def __getitem__(self, rows: slice | np.ndarray) -> WindowBatch:
        return WindowBatch(self.start[rows], self.length[rows], self.text[rows])

    @property
    def is_language(self) -> np.ndarray:
        return self.text != GOAL_IMAGE


def concat(*batches: WindowBatch) -> WindowBatch:
    return WindowBatch(*(np.concatenate([getattr(b, name) for b in batches]) for name in ("start", "length", "text")))


def _lengths(rng: np.random.Generator, n: int, low: int, high: int, room: np.ndarray) -> np.ndarray:
    return np.minimum(rng.integers(low, high + 1, size=n), room)


def language_windows(split: Split, n: int, low: int, high: int, end_share: float,
                     rng: np.random.Generator) -> WindowBatch:
    """n sub-windows of the split's language windows (drawn uniformly), each with one of its wordings."""
    pick = rng.integers(0, len(split), size=n)
    first, last = split.first[pick], split.last[pick]
    length = _lengths(rng, n, low, high, last - first + 1)
    uniform = first + (rng.random(n) * (last - first + 2 - length)).astype(np.int64)
    start = np.where(rng.random(n) < end_share, last + 1 - length, uniform)
    text = split.options[pick, (rng.random(n) * split.option_count[pick]).astype(np.int64)]
    return WindowBatch(start, length, text)


def goal_windows(split: Split, n: int, low: int, high: int, rng: np.random.Generator) -> WindowBatch:
    """n windows anywhere in the split's play (a recording in proportion to its frames), goal: the last frame."""
    ranges = split.play[split.play[:, 1] - split.play[:, 0] >= low]
    if len(ranges) == 0 or n == 0:
        return WindowBatch(*(np.zeros(0, np.int64) for _ in range(3)))
    sizes = ranges[:, 1] - ranges[:, 0]
    which = np.searchsorted(np.cumsum(sizes), rng.integers(0, sizes.sum(), size=n), side="right")
    length = _lengths(rng, n, low, high, sizes[which])
    start = ranges[which, 0] + (rng.random(n) * (sizes[which] - length + 1)).astype(np.int64)
    return WindowBatch(start, length, np.full(n, GOAL_IMAGE, np.int64))


def frame_rows(batch: WindowBatch, frames: int) -> tuple[np.ndarray, np.ndarray]:
    """(B, frames) rows of each window padded by repeating its last row, and the (B, frames) mask of real ones."""
    steps = np.arange(frames)[None, :]
    mask = steps < batch.length[:, None]
    return batch.start[:, None] + np.minimum(steps, batch.length[:, None] - 1), mask


def gather(data: PolicyData, batch: WindowBatch, frames: int) -> dict[str, np.ndarray]:
    """A batch's arrays: inputs (B, T, D) float32, actions (B, T, 7) with the hold action on padding, mask
    (B, T), text (B,). The goal image of a goal window is inputs[:, -1]: its last frame, as padded."""
    rows, mask = frame_rows(batch, frames)
    actions = data.actions[rows]
    actions[..., :6] *= mask[..., None]  # hold: no arm motion; the gripper's command is the last frame's
    return {"inputs": data.inputs[rows].astype(np.float32), "actions": actions, "mask": mask, "text": batch.text}
