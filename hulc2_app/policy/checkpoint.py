"""Policy checkpoints: a run folder (training/run_folder.py) whose config.json says kind "policy" and its format
version, and whose model.pt is a plain float16 state_dict (every kind's format, training/checkpoint.py: read
with weights_only, never unpickled freely, and checked against the model config.json describes).

config.json holds what acting needs besides the weights: the model config (with the input parts the data
gave), the sentence encoder's name, the image features' encoder keys (a vision policy must be fed the same
features live) and the cached image sizes they were computed at.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from hulc2_app.policy.config import PolicyConfig
from hulc2_app.policy.model import PolicyModel
from hulc2_app.training.checkpoint import CheckpointError, load_weights
from hulc2_app.training.run_folder import CONFIG, WEIGHTS, read_run_config

FORMAT_VERSION = 2  # 2: state inputs show angles as sines and cosines
KIND = "policy"


def read_config(folder: str | Path) -> dict:
    """A run's config.json, checked to be a policy checkpoint this version reads; CheckpointError says why not."""
    return read_run_config(folder, KIND, FORMAT_VERSION, CheckpointError, "policy")


def model_config(meta: dict, folder: str | Path) -> PolicyConfig:
    """The model config a run's config.json describes; CheckpointError if this version cannot build it."""
    try:
        return PolicyConfig(**meta["model"])
    except (KeyError, TypeError, ValueError) as exc:  # ValueError: ConfigError, a value out of range
        raise CheckpointError(f"{Path(folder) / CONFIG} describes a policy this version cannot build ({exc}); "
                              "train the policy again") from None


def load_policy(folder: str | Path, action_mode: str | None = None) -> tuple[PolicyModel, dict]:
    """(the model in eval mode on the CPU with the run's weights, its config.json); action_mode overrides how it
    acts ("sample" or "mode"). CheckpointError for a folder that is no usable policy checkpoint."""
    meta = read_config(folder)
    config = model_config(meta, folder)
    if action_mode is not None:
        config = replace(config, action_mode=action_mode)
    model = PolicyModel(config)
    load_weights(model, Path(folder) / WEIGHTS)
    return model.eval(), meta
