"""Synthetic play for the policy's tests: two instructions a policy must tell apart, and a tiny policy run."""

import io
from pathlib import Path

import numpy as np

from hulc2_app.policy.config import PolicyConfig, PolicyTrainConfig
from hulc2_app.policy.data import PolicyData, Split
from hulc2_app.policy.train import train

LENGTH = 24  # frames of a synthetic episode
TINY_POLICY = {"part_dim": 16, "part_hidden": 32, "d_model": 32, "heads": 4, "layers": 1, "feedforward": 64,
        "categoricals": 8, "classes": 8, "proposal_hidden": 64, "goal_hidden": 64, "decoder_hidden": 64,
        "decoder_layers": 1, "mixtures": 3, "action_mode": "mode"}
TEXTS = ("slide it to the right", "slide it to the left")


def synthetic_play(episodes: int = 40, seed: int = 0) -> PolicyData:
    """Episodes from the same start frames: "right" moves +x with the gripper open, "left" -x with it closed. A
    frame shows the position, the time and two noise inputs, so the first frames cannot tell the two apart."""
    rng = np.random.default_rng(seed)
    inputs, actions = [], []
    for e in range(episodes):
        sign = 1.0 if e % 2 == 0 else -1.0
        action = np.zeros((LENGTH, 7), np.float32)
        action[:, 0], action[:, 6] = 0.6 * sign, sign
        position = np.concatenate([[0.0], np.cumsum(0.05 * action[:-1, 0])])
        inputs.append(np.stack([position, np.arange(LENGTH) / LENGTH, *rng.normal(size=(2, LENGTH))], 1))
        actions.append(action)
    first = np.arange(episodes) * LENGTH

    def split(rows: np.ndarray) -> Split:
        return Split(np.stack([first[rows], first[rows] + LENGTH], 1), first[rows], first[rows] + LENGTH - 1,
                     (rows % 2)[:, None], np.ones(len(rows), np.int64), ("slide",) * len(rows))

    every = np.arange(episodes)
    return PolicyData(np.concatenate(inputs).astype(np.float32), np.concatenate(actions), (("toy", 4),), ("toy",),
                      np.array([0, episodes * LENGTH]), TEXTS, split(every[:episodes * 3 // 4]),
                      split(every[episodes * 3 // 4:]))


def embeddings() -> np.ndarray:
    vectors = np.random.default_rng(1).normal(size=(len(TEXTS), 384)).astype(np.float32)
    return vectors / np.linalg.norm(vectors, axis=1, keepdims=True)


def tiny_policy(out: Path) -> Path:
    """A tiny policy trained for one epoch on synthetic play (about a second): a real run folder."""
    config = PolicyTrainConfig(epochs=1, language_batch=8, goal_batch=8, window_min=8, window_max=16,
                               val_windows=16)
    train(synthetic_play(8), embeddings(), out, PolicyConfig(**TINY_POLICY), config, log=io.StringIO())
    return out
