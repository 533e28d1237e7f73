"""Policy runs in a models folder: which are usable, and the one the agent acts with.

The policy's run folders sit in models/ beside the affordance model's and the gripper encoders' (config.json
says each one's kind); the chosen policy is models/active.json's "policy" key, next to the affordance model's
"affordance" key (training/run_folder.py RunKind: listing, checking and choosing are the same for every kind).
"""

from __future__ import annotations

from pathlib import Path

import torch

from hulc2_app.policy.checkpoint import KIND, model_config, read_config
from hulc2_app.policy.config import PolicyConfig, PolicyTrainConfig, policy_configs
from hulc2_app.policy.model import PolicyModel
from hulc2_app.training.checkpoint import CheckpointError, check_kept, check_weights, kept_figure
from hulc2_app.training.model_kind import Metric, ModelKind
from hulc2_app.training.run_folder import CONFIG, WEIGHTS, Run, RunKind

FIGURES = ("val_nll", "val_gripper_accuracy")  # what the runs list says of a kept validation (summary)


def check_policy(folder: str | Path) -> dict:
    """A policy run's config.json once the run is known to load: this version's format, a model it can build,
    weights that fit it (names and shapes, built on the meta device: no weights copied) and a kept validation
    that can be listed."""
    folder = Path(folder)
    meta = read_config(folder)
    config = model_config(meta, folder)
    try:
        with torch.device("meta"):
            model = PolicyModel(config)
    except Exception as exc:  # noqa: BLE001 - config.json's sizes reach torch's constructors, which refuse one out of
        # range in many ways (ValueError, TypeError, RuntimeError: an overflowing size)
        raise CheckpointError(f"{folder / CONFIG} describes a policy this version cannot build ({type(exc).__name__}: "
                              f"{str(exc).splitlines()[0] if str(exc) else ''}); train the policy again") from None
    check_weights(model, folder / WEIGHTS)
    check_kept(folder, FIGURES)
    return meta


def summary(best: dict) -> str:
    """A kept validation in words: the action NLL per frame and the gripper accuracy."""
    return f"{kept_figure(best, 'val_nll')} nats  {kept_figure(best, 'val_gripper_accuracy', 100, 0)}% gripper"


RUNS = RunKind(KIND, check_policy, CheckpointError, summary, score="val_nll")


def list_policies(models_dir: str | Path) -> list[Run]:
    """Every policy run in the models folder, newest first; an unusable one says why in its problem."""
    return RUNS.runs(models_dir)


def active_policy(models_dir: str | Path, runs: list[Run] | None = None) -> Run | None:
    """The policy the agent acts with: the chosen one if usable, else the usable one with the lowest validation
    NLL, else None;
    `runs` is list_policies(models_dir) when the caller has it already."""
    return RUNS.active(models_dir, runs)


def set_active_policy(models_dir: str | Path, name: str) -> Run:
    """Choose the policy the agent acts with (the affordance model's choice stays); CheckpointError, saying why,
    for a run that is missing, not a policy or cannot be loaded."""
    return RUNS.set_active(models_dir, name)

_NLL, _GRIPPER = Metric("val_nll", "action NLL", "nats"), Metric("val_gripper_accuracy", "gripper accuracy", "%", 100.0)
# arm error: mean |action - the mixture's mean| over the arm's relative action dimensions (in [-1, 1]); the policy
# validates every few hundred steps (several times an epoch), so its curves are drawn against steps
MODEL = ModelKind("policy", "policy", RUNS, "Use for the agent", (PolicyTrainConfig, PolicyConfig), policy_configs,
                  (_NLL, _GRIPPER), (_NLL, _GRIPPER, Metric("val_arm_error", "arm error", "")), axis="step")
