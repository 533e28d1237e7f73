"""The HULC policy's and its training's settings, with their defaults, bounds and help in one place.

The model is the HULC paper's (Mees et al. 2022) with its widths scaled for two CPU cores; every size is
a setting, so the paper's (2048-wide goal encoders and decoder, ...) are reachable by config. The
fields are the one source of the settings: each config checks itself when built, and the command
line's flags (`train policy`) and the Train tab's form are made from them (training/settings.py).
Torch-free, so the command line and the Train tab show the defaults without loading it.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any

from hulc2_app.config import DATA
from hulc2_app.training.device import DEVICES
from hulc2_app.training.settings import ConfigError, FormField, check_settings, setting, split_values

OBS_KINDS = ("vision", "state")
STARTS = ("home", "handover")  # where `evaluate policy` starts a trial (evaluate/tasks.py)
MAX_STEPS = 180  # a trial's step budget: CALVIN's 360 steps at 30 Hz, 12 s
ACTION_MODES = ("sample", "mode", "mean")


@dataclass(frozen=True)
class PolicyConfig:
    """Model sizes and losses. Defaults: the paper's structure at CPU widths (paper sizes in the help)."""

    obs: str = setting("vision", "what the policy sees: vision (frozen image features of both cameras) or state "
                                 "(robot_obs and scene_obs: privileged, the upper bound of what the data allows)",
                       flag="obs", choices=OBS_KINDS, form=FormField("Observation", choices=OBS_KINDS))
    # the paper's policy sees no proprioception; 1 adds robot_obs as a third input of a vision policy
    proprio: int = setting(0, "1: a vision policy also sees robot_obs (the paper's sees none)", flag="proprio",
                           choices=(0, 1), form=FormField("Proprioception", choices=(0, 1)))
    part_dim: int = setting(64, "embedding of each input (camera or state part) per frame (paper: 64 per camera)", low=1)
    part_hidden: int = setting(256, "hidden units of each input's projection (paper: 512)", low=1)
    d_model: int = setting(128, "width of the plan recognition transformer (paper: 128)", low=8)
    heads: int = setting(8, "attention heads of the plan recognition transformer (paper: 8)", low=1)
    layers: int = setting(2, "layers of the plan recognition transformer (paper: 2)", low=1, high=12)
    feedforward: int = setting(256, "feed-forward width inside the transformer", low=1)
    # the learned position table: the longest window a plan is recognised over
    positions: int = setting(32, "learned positions of the transformer: the longest training window", low=2, high=512)
    categoricals: int = setting(32, "categorical latents of the plan (paper: 32)", low=1)
    classes: int = setting(32, "classes of each plan categorical (paper: 32)", low=2)
    proposal_hidden: int = setting(256, "hidden units of the plan proposal MLP (paper: 2048)", low=1)
    goal_dim: int = setting(32, "size of the latent goal both goal encoders map into (paper: 32)", low=1)
    goal_hidden: int = setting(256, "hidden units of the language and image goal encoders (paper: 2048)", low=1)
    language_dim: int = setting(384, "size of the instruction embedding (the sentence encoder's output)", low=1)
    # 128, not 256: the GRU's steps are most of a training step on a CPU; 256 trained at 170 windows/s on one
    # core where 128 trains at 260
    decoder_hidden: int = setting(128, "hidden units of the action decoder's GRU (paper: 2048)", low=1)
    decoder_layers: int = setting(2, "layers of the action decoder's GRU (paper: 2)", low=1, high=8)
    mixtures: int = setting(10, "logistic mixture components per arm action (paper: 10)", low=1)
    bins: int = setting(256, "bins of the discretised logistic over [-1, 1] (paper: 256)", low=2)
    # -3 (scales of at least 0.05, a millimetre a step), not the paper's -7: scripted play repeats exact values
    # (half of each arm dim is exactly 0), and with -7 the likelihood was won by ever narrower components at
    # those values while every frame got the same mixture: no conditioning on the frames in 1850 steps (the
    # mixture mean's correlation with the recorded action ~0, against 0.4-0.7 with -3 after 600 steps)
    log_scale_min: float = setting(-3.0, "floor of the logistic components' log scales (paper: -7)", low=-10, high=0)
    kl_beta: float = setting(0.01, "weight of the plan KL (paper: 0.01)", low=0)
    kl_balance: float = setting(0.8, "KL balancing: share that trains the prior towards the posterior (paper: 0.8)",
                                low=0, high=1)
    clip_weight: float = setting(3.0, "weight of the contrastive visuo-lingual loss (paper: 3; 0: off)",
                                 flag="clip-weight", low=0)
    # inference: the paper replans every 30 steps and samples plan and actions; "mode" takes the most likely plan
    # classes and mixture component, "mean" the most likely plan and the mixture's mean. "mode" by default: a
    # state policy solved 63% of 172 handover trials with it, 54% with "mean" and 48% sampling (docs/experiments.md)
    replan_every: int = setting(30, "steps between new plans at inference (paper: 30)", low=1)
    action_mode: str = setting("mode", "inference: sample plan and actions (the paper), the most likely plan and "
                                       "component (mode), or the most likely plan and the mixture's mean (mean)",
                               choices=ACTION_MODES)
    # filled in from the data at training (not settings): the per-frame inputs' names and widths
    input_parts: tuple[tuple[str, int], ...] = ()

    def __post_init__(self) -> None:
        check_settings(self)
        if self.d_model % self.heads:
            raise ConfigError(f"d model ({self.d_model}) must be a multiple of the heads ({self.heads})", "d_model")
        parts = tuple((str(name), int(width)) for name, width in self.input_parts)  # a JSON list from a run
        if any(width < 1 for _, width in parts):
            raise ConfigError(f"every input part needs a width of at least 1, not {parts!r}")
        object.__setattr__(self, "input_parts", parts)  # frozen: set once, while being built

    @property
    def frame_dim(self) -> int:
        """Width of a frame's embedding: the parts' embeddings side by side."""
        return self.part_dim * len(self.input_parts)

    @property
    def plan_dim(self) -> int:
        return self.categoricals * self.classes

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class PolicyTrainConfig:
    """How `train policy` trains; the command line's and the Train tab's defaults (the form shows its fields in
    this order).

    Windows are 16-32 frames at our 15 Hz (1.1-2.1 s). The paper samples 16-32 frames at CALVIN's 30 Hz
    (0.5-1.1 s) inside its language windows: a plan is a part of a task, not a whole one. Our skills take
    60-150 steps and an annotated window holds a whole task (24-192 frames), so at 15 Hz the same frame
    counts are, as there, a part of a task, twice as long in time. The longest window (32) is the
    replanning interval (30) plus a little: one plan is followed for 30 steps at inference, so training
    must show plans that long. Half the language windows end where the annotated window ends
    (`language_end_share`): annotated windows end the moment their task is done, so that is the
    interaction a policy must finish after a handover; the rest start anywhere in the window (the approach).
    """

    data_fraction: float = setting(1.0, "share of each recording's training play (and its language windows) to use",
                                   flag="data-fraction", low=0, high=1, low_open=True,
                                   form=FormField("Data fraction", low=0.05, high=1.0, step=0.05, slider=True))
    val_fraction: float = setting(0.2, "language windows starting in this last share of each recording validate",
                                  flag="val-fraction", low=0, high=1, low_open=True, high_open=True,
                                  form=FormField("Validation share", low=0.1, high=0.5, step=0.05, slider=True))
    # an epoch: as many steps as make the goal windows start once at every training frame on average
    epochs: int = setting(10, "passes over the training play", flag="epochs", low=1,
                          form=FormField("Epochs", low=1, high=1000, step=1))
    minutes: float | None = setting(None, "wall-clock budget: training stops when it is spent", flag="minutes",
                                    low=0, low_open=True, optional=True,
                                    form=FormField("Minutes (0: no limit)", low=0.0, step=1.0, initial=60.0,
                                                   none_shown_as=0.0))
    language_batch: int = setting(32, "language windows per optimiser step (over all processes; paper: 32 a GPU)",
                                  flag="language-batch", low=1)
    goal_batch: int = setting(32, "goal-image windows over all play per step (paper: 32 a GPU; 0: language only)",
                              flag="goal-batch", low=0)
    window_min: int = setting(16, "shortest training window in frames (15 Hz)", low=2)
    window_max: int = setting(32, "longest training window in frames (15 Hz); shorter ones are padded to it", low=2)
    language_end_share: float = setting(0.5, "share of language windows that end where their annotation ends",
                                        low=0, high=1)
    # 1e-3, not the paper's 2e-4: an hour on a CPU is ~15k steps, not the paper's 45 GPU-hours, and at 2e-4 the
    # decoder had learnt half as much about the frames after 600 steps (correlation 0.2-0.3 against 0.4-0.7)
    lr: float = setting(1e-3, "peak learning rate (paper: 2e-4); it follows a cosine down to lr_floor",
                        flag="lr", low=0, low_open=True)
    lr_floor: float = setting(0.05, "share of the learning rate left at the end", low=0, high=1)
    grad_clip: float = setting(1.0, "largest gradient norm (0: no clipping)", low=0)
    eval_every_steps: int = setting(500, "optimiser steps between validations", low=1)
    val_windows: int = setting(512, "validation windows drawn once from the held-out language windows", low=1)
    # one thread: the model's matrices are small, and on a busy machine (the app's sim loop, other jobs) two
    # threads waiting for each other made a step ten times slower than one thread (3.9 s against 0.38 s)
    threads: int = setting(1, "CPU threads of a training process (0: torch's default, one per core)", flag="threads",
                           low=0)
    seed: int = setting(0, "seed of the split, the initial weights and the windows", flag="seed", low=0)
    device: str = setting("auto", "where to train: auto (CUDA when present, else the CPU), cpu or cuda",
                          flag="device", choices=DEVICES)

    def __post_init__(self) -> None:
        check_settings(self)
        if self.window_min > self.window_max:
            raise ConfigError(f"window min ({self.window_min}) must be at most window max ({self.window_max})",
                              "window_min")


def policy_configs(values: Mapping[str, Any]) -> tuple[PolicyConfig, PolicyTrainConfig]:
    """The model and training configs for settings given by field name (the command line's or the Train tab's
    form's), the rest at their defaults; ConfigError for a value out of range or a name that is no setting."""
    model, train = split_values(values, PolicyConfig, PolicyTrainConfig)
    return PolicyConfig(**model), PolicyTrainConfig(**train)


@dataclass(frozen=True)
class GripperEncoderConfig:
    """GripperNet's sizes: HULC's gripper conv stack (8x8/4 32, 4x4/2 64, 3x3/1 64) and one layer to `dim`."""

    image_size: int = setting(DATA.cache_gripper_size, "input size in pixels: the cache's gripper image size",
                              low=36, high=512)
    dim: int = setting(128, "features per frame", low=8, high=1024)

    def __post_init__(self) -> None:
        check_settings(self)


@dataclass(frozen=True)
class GripperTrainConfig:
    """How the gripper encoder is pre-trained (train_gripper_encoder)."""

    # 3000 steps of 64 frames: ~3 CPU-minutes, 16 minutes on a busy 2-core machine. On 2 hours of play the
    # nearest block's validation error fell from 2.3 cm at 1000 steps to 1.8 cm at 2500 and then held
    minutes: float = setting(20.0, "wall-clock budget (training stops at the budget or the steps, whichever "
                                   "comes first)", flag="minutes", low=0, low_open=True,
                             form=FormField("Minutes", low=0.5, step=1.0))
    steps: int = setting(3000, "optimiser steps at most", flag="steps", low=1,
                         form=FormField("Steps", low=100, high=100000, step=100))
    batch_size: int = setting(64, "frames per optimiser step", flag="batch", low=1)
    lr: float = setting(1e-3, "peak learning rate; it follows a cosine down to lr_floor", low=0, low_open=True)
    lr_floor: float = setting(0.05, "share of the learning rate left at the end", low=0, high=1)
    shift_pad: int = setting(4, "random-shift augmentation in pixels (HULC's for the gripper camera)", low=0, high=16)
    val_fraction: float = setting(0.1, "the last share of each recording validates", flag="val-fraction", low=0,
                                  high=1, low_open=True, high_open=True,
                                  form=FormField("Validation share", low=0.05, high=0.5, step=0.05, slider=True))
    eval_every_steps: int = setting(500, "steps between validations", low=1)
    seed: int = setting(0, "seed of the initial weights and the batches", flag="seed", low=0)
    device: str = setting("auto", "where to train: auto (CUDA when present, else the CPU), cpu or cuda",
                          flag="device", choices=DEVICES)

    def __post_init__(self) -> None:
        check_settings(self)
