"""The affordance model's and its training's settings, with their defaults, bounds and help in one place.

The fields are the one source of the settings: each config checks itself when built, the command line's
flags (`train affordance`) and the Train tab's form are made from them (training/settings.py). Free of
torch, so the command line and the Train tab can show the defaults without loading it.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from typing import Any

from hulc2_app.training.device import DEVICES
from hulc2_app.training.settings import ConfigError, FormField, check_settings, setting, split_values

DEPTH_HEADS = ("pixel", "pixel-language", "reference")
PIXEL_HEADS = ("pixel", "pixel-language")  # the heads that read the depth at a pixel (model.pixel_code)
IMAGE_ENCODER = ("train", "frozen")
DECODER_BLOCKS = 5  # the U-Net's up-blocks: four skips (layer3 .. stem), then full resolution


def decoder_channels_for(width: int) -> tuple[int, ...]:
    """The U-Net decoder's channels for an encoder of this width: the reference's (512, 256, 128, 64, 32)
    scaled from ResNet-18's 64, the last block at half the width."""
    return tuple(width * k for k in (8, 4, 2, 1)) + (max(width // 2, 4),)


@dataclass(frozen=True)
class AffordanceConfig:
    """Model sizes; the defaults are the reference's at 128x128 input for a CPU, but for the depth head."""

    image_size: int = setting(128, "input image size in pixels (the static camera's 200 px frames are resized)",
                              flag="size", low=32, high=512, multiple_of=32,
                              form=FormField("Image size", choices=(64, 96, 128, 160)))
    # channels of the first stage: ResNet-18 has 64; 16 trains 2.5x faster than 32 on 2 cores, so it fits
    # three times the epochs into 30 minutes, and measured better (README, Affordances)
    width: int = setting(16, "channels of the first encoder stage (ResNet-18: 64)", flag="width", low=4, high=128,
                         form=FormField("Width", choices=(8, 16, 32, 64)))
    language_dim: int = setting(384, "size of the instruction embedding (the sentence encoder's output)", low=1)
    language_hidden: int = setting(1024, "size of the language projection the decoder is conditioned on", low=1)
    # None: derived from the width (decoder_channels_for); runs store the channels they were built with
    decoder_channels: tuple[int, ...] | None = None
    conditioned_blocks: int = setting(3, "decoder blocks the language multiplies", low=0, high=DECODER_BLOCKS)
    depth_hidden: int = setting(256, "hidden units of the depth head", low=1)
    # "pixel": the depth is learnt as a function of where the object is in the fixed static camera's image
    # (the label pixel in training, the argmax when predicting); "pixel-language": of that and the instruction (a
    # release above a block and a grasp of that block lie at nearly one pixel), which put the sliding door's handle
    # 2-3 cm low for a held-out wording (docs/experiments.md); "reference": an MLP on the bottleneck and the
    # language, as the HULC++ paper, which overfits on an hour of play
    depth_head: str = setting("pixel", "pixel: the depth is learnt as a function of the object's pixel (the camera "
                                       "is fixed); pixel-language: of its pixel and the instruction; reference: an "
                                       "MLP on the bottleneck and the language (the HULC++ paper's)",
                              flag="depth-head", choices=DEPTH_HEADS)
    # the pixel head's input: sines and cosines at 1, 2, 4, 8 cycles per image (6 fits noise)
    depth_octaves: int = setting(4, "frequencies of the pixel depth head's input", low=0, high=12)

    def __post_init__(self) -> None:
        check_settings(self)
        channels = decoder_channels_for(self.width) if self.decoder_channels is None else tuple(self.decoder_channels)
        if len(channels) != DECODER_BLOCKS or not all(isinstance(c, int) and c > 0 for c in channels):
            raise ConfigError(f"decoder channels must be {DECODER_BLOCKS} positive whole numbers, not {channels!r}")
        object.__setattr__(self, "decoder_channels", channels)  # frozen: set once, while being built

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class TrainConfig:
    """How `train affordance` trains; the command line's and the Train tab's defaults come from here (the
    form shows its fields in this order)."""

    data_fraction: float = setting(1.0, "share of training windows to use", flag="data-fraction",
                                   low=0, high=1, low_open=True,
                                   form=FormField("Data fraction", low=0.05, high=1.0, step=0.05, slider=True))
    val_fraction: float = setting(0.2, "windows starting in this last share of each recording validate",
                                  flag="val-fraction", low=0, high=1, low_open=True, high_open=True,
                                  form=FormField("Validation share", low=0.1, high=0.5, step=0.05, slider=True))
    epochs: int = setting(30, "passes over the training windows", flag="epochs", low=1,
                          form=FormField("Epochs", low=1, high=1000, step=1))
    # the form starts at a budget (30 minutes) so a run started with one click cannot hold the cores all day;
    # the command line's default runs every epoch
    minutes: float | None = setting(None, "wall-clock budget: training validates and stops when it is spent",
                                    flag="minutes", low=0, low_open=True, optional=True,
                                    form=FormField("Minutes (0: no limit)", low=0.0, step=1.0, initial=30.0,
                                                   none_shown_as=0.0))
    batch_size: int = setting(32, "samples per optimiser step (over all processes)", flag="batch", low=1)
    lr: float = setting(1e-4, "peak learning rate; it follows a cosine down to lr_floor over the run",
                        low=0, low_open=True)
    lr_floor: float = setting(0.05, "share of the learning rate left at the end", low=0, high=1)
    # the pixel depth head's peak: a small MLP fitting a depth map from scratch, which at 1e-4 needed ~1000
    # steps to learn anything and at 1e-3 fits within ~100 (README, Affordances)
    depth_lr: float = setting(1e-3, "peak learning rate of the pixel depth head", low=0, low_open=True)
    shift_pad: int = setting(8, "random-shift augmentation: pad by this many pixels, crop back at random", low=0)
    counterfactual_weight: float = setting(0.3, "weight of the counterfactual-instruction loss (0: off)",
                                           flag="counterfactual-weight", low=0)
    colour_swap: float = setting(0.5, "share of training samples shown with red and blue exchanged, image and words "
                                      "(0: off)", flag="colour-swap", low=0, high=1)
    # labels reach this many frames back from their interaction (within the window): 30 is HULC++'s 2 s; a whole
    # window (192) holds its approach from wherever the hand was, not only the last moments near the object
    label_horizon: int = setting(30, "frames labelled before each interaction, within its window",
                                 flag="label-horizon", low=1)
    # the hand elsewhere in the image than at the labelled object (affordance/arm_away.py): against learning "where
    # the hand is"; renders are made once before training (~10 ms a frame) and kept beside the cache. On by default:
    # from chain start states it found the drawer in 73% instead of 0% (README, Affordances; docs/experiments.md)
    arm_away: float = setting(0.5, "share of training samples shown re-rendered from their recorded state with the "
                                   "arm moved away (home or a random pose; the objects untouched; 0: off)",
                              flag="arm-away", low=0, high=1)
    # validate after an epoch once this many steps have passed since the last validation (and at
    # least ~10 times a run): a pass over the validation split costs about 40 s on 2 cores, which
    # would eat most of the budget if small datasets validated after each of their short epochs
    eval_every_steps: int = setting(100, "steps between validations (at epoch ends)", low=1)
    # the HULC++ paper's figures as targets, which scale the two errors in train.selection_score
    target_pixel_error: float = setting(8.0, "pixel error target (200 px image) of model selection", low=0, low_open=True)
    target_depth_error_m: float = setting(0.03, "depth error target (m) of model selection", low=0, low_open=True)
    # "frozen" trains the decoder and heads on an --init run's encoder: policies read that encoder's features
    # (policy/encoders.py), so they stay valid and need no retraining
    image_encoder: str = setting("train", "train: every weight learns; frozen: the image encoder keeps its weights "
                                          "(from --init), so policies trained on its features stay valid",
                                 flag="image-encoder", choices=IMAGE_ENCODER)
    seed: int = setting(0, "seed of the split, the initial weights and the augmentation", flag="seed", low=0)
    device: str = setting("auto", "where to train: auto (CUDA when present, else the CPU), cpu or cuda",
                          flag="device", choices=DEVICES)
    model: AffordanceConfig = field(default_factory=AffordanceConfig)

    def __post_init__(self) -> None:
        check_settings(self)


def training_config(values: Mapping[str, Any]) -> TrainConfig:
    """The training config for settings given by field name (the command line's or the Train tab's form's),
    the rest at their defaults; ConfigError for a value out of range or a name that is no setting."""
    train, model = split_values(values, TrainConfig, AffordanceConfig)
    return TrainConfig(**train, model=AffordanceConfig(**model))
