"""A trained policy as an Agent (tasks/episode.py): the instruction embedded once per reset, then one model step
per observation.

A frame's inputs are made from the observation the way training read them from the cache: robot_obs and
scene_obs with their angles as sines and cosines (policy/data.py state_inputs), or each camera's image
through a live encoder (vision), which must be the encoder whose features the policy trained on (its keys
are checked against the checkpoint's) and must resize a live image as the cache did (record/cache.py
resize_image) before encoding it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Protocol

import numpy as np

from hulc2_app.errors import Hulc2Error
from hulc2_app.language import SentenceEncoder, clean_instruction, shared_encoder
from hulc2_app.policy.checkpoint import load_policy
from hulc2_app.policy.data import state_inputs
from hulc2_app.sim.observation import Observation
from hulc2_app.tasks.catalog import Task


class PolicyError(Hulc2Error, RuntimeError):
    """The policy cannot act on what it was given; the message says what is missing."""


class LiveEncoder(Protocol):
    """The frozen image encoders, one frame at a time."""

    def key(self, camera: str) -> str:
        """The encoder key of this camera's features (record/features.py encoder_key)."""
        ...

    def encode(self, camera: str, image: np.ndarray) -> np.ndarray:
        """(D,) features of one uint8 (H, W, 3) image at the camera's native size."""
        ...


def frame_inputs(parts: tuple[tuple[str, int], ...], obs: Observation, encoder: LiveEncoder | None) -> np.ndarray:
    """One frame's inputs (D,) in the columns' order of the training data (policy/data.py input_parts)."""
    columns = []
    for name, width in parts:
        if name in ("robot_obs", "scene_obs"):
            value = state_inputs(name, obs[name])
        else:
            image = obs.get(f"rgb_{name}")
            if image is None or encoder is None:
                raise PolicyError(f"a vision policy needs the {name} camera's image and an encoder; this observation "
                                  "has no images (a physics-only environment?) or no encoder was given")
            value = encoder.encode(name, image)
        value = np.asarray(value, np.float32).reshape(-1)
        if value.shape != (width,):
            raise PolicyError(f"the policy's {name} input has {width} values, this frame's has {value.size}")
        columns.append(value)
    return np.concatenate(columns)


class PolicyAgent:
    """Acts with a trained policy; phase "policy". `language` defaults to the sentence encoder the run trained
    with; action_mode overrides the run's (policy/config.py ACTION_MODES: "sample" is the paper's)."""

    phase = "policy"

    def __init__(self, checkpoint: str | Path, encoder: LiveEncoder | None = None,
                 language: SentenceEncoder | None = None, action_mode: str | None = None, seed: int = 0) -> None:
        self.model, self.meta = load_policy(checkpoint, action_mode)
        self.parts = self.model.config.input_parts
        keys = self.meta.get("features") or {}
        if keys and encoder is None:
            raise PolicyError(f"{checkpoint} is a vision policy: it needs the image encoders it was trained with")
        for camera, key in keys.items():
            if encoder is not None and encoder.key(camera) != key:
                raise PolicyError(f"{checkpoint} trained on {camera} features of encoder {key}, not of the given "
                                  f"encoder {encoder.key(camera)}; use the encoder it was trained with")
        self.encoder = encoder
        self.language = language or shared_encoder(self.meta["language_model"])
        self.seed = seed
        self._goal = None
        self._instruction: str | None = None
        self._episodes = 0

    def reset(self, instruction: str, obs: Observation, task: Task | None = None) -> None:
        """A new instruction: embedded (each string once), the plan and the decoder's state forgotten. The task is
        not read: the policy goes by the words alone."""
        try:
            text = clean_instruction(instruction)
        except ValueError as exc:
            raise PolicyError(f"the instruction cannot be used: {exc}") from None
        self._goal = self.model.encode_language(self.language.encode([text])[0])
        self._instruction = text
        self.model.reset(seed=self.seed + self._episodes)  # every rollout its own, repeatable draws
        self._episodes += 1

    def act(self, obs: Observation) -> np.ndarray:
        """The next rel action in [-1, 1] (gripper +1 open / -1 closed)."""
        if self._goal is None:
            raise PolicyError("the policy was asked to act before it was given an instruction")
        return self.model.step(frame_inputs(self.parts, obs, self.encoder), self._goal)

    def info(self) -> dict:
        return {"phase": self.phase, "instruction": self._instruction, "steps": self.model.steps,
                "replans": self.model.replans}
