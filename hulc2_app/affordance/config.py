"""The affordance model's and its training's settings, with their defaults in one place.

Free of torch, so the command line and the Train tab can show the defaults without loading it.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

DEPTH_HEADS = ("pixel", "reference")


def decoder_channels_for(width: int) -> tuple[int, ...]:
    """The U-Net decoder's channels for an encoder of this width: the reference's (512, 256, 128, 64, 32)
    scaled from ResNet-18's 64, the last block at half the width."""
    return tuple(width * k for k in (8, 4, 2, 1)) + (max(width // 2, 4),)


@dataclass(frozen=True)
class AffordanceConfig:
    """Model sizes; the defaults are the reference's at 128x128 input for a CPU, but for the depth head."""

    image_size: int = 128
    # channels of the first stage: ResNet-18 has 64; 16 trains 2.5x faster than 32 on 2 cores, so it fits
    # three times the epochs into 30 minutes, and measured better (README, Affordances)
    width: int = 16
    language_dim: int = 384  # sentence encoder output
    language_hidden: int = 1024
    decoder_channels: tuple[int, ...] = decoder_channels_for(16)
    conditioned_blocks: int = 3
    depth_hidden: int = 256
    # "pixel": the depth is learnt as a function of where the object is in the fixed static camera's image
    # (the label pixel in training, the argmax when predicting); "reference": an MLP on the bottleneck and
    # the language, as the HULC++ paper, which overfits on an hour of play (README, Affordances)
    depth_head: str = "pixel"
    depth_octaves: int = 4  # the pixel head's input: sines and cosines at 1, 2, 4, 8 cycles per image (6: noise)

    def __post_init__(self) -> None:
        if self.depth_head not in DEPTH_HEADS:
            raise ValueError(f"unknown depth head {self.depth_head!r}; choose one of: {', '.join(DEPTH_HEADS)}")

    def to_dict(self) -> dict:
        return asdict(self)

@dataclass(frozen=True)
class TrainConfig:
    """How `train affordance` trains; the command line's and the Train tab's defaults come from here."""

    epochs: int = 30
    minutes: float | None = None  # wall-clock budget: no epoch starts that would end past it
    batch_size: int = 32
    lr: float = 1e-4  # the peak; it follows a cosine down to lr_floor over the run (train.learning_rate)
    lr_floor: float = 0.05  # share of lr left at the end
    # the pixel depth head's peak: a small MLP fitting a depth map from scratch, which at 1e-4 needed ~1000
    # steps to learn anything and at 1e-3 fits within ~100 (README, Affordances)
    depth_lr: float = 1e-3
    data_fraction: float = 1.0
    val_fraction: float = 0.2
    shift_pad: int = 8  # random-shift augmentation: pad by this many pixels, crop back at random
    counterfactual_weight: float = 0.3  # 0 turns the counterfactual loss off (counterfactual.py)
    colour_swap: float = 0.5  # share of training samples shown with red and blue exchanged (colour_swap.py)
    # validate after an epoch once this many steps have passed since the last validation (and at
    # least ~10 times a run): a pass over the validation split costs about 40 s on 2 cores, which
    # would eat most of the budget if small datasets validated after each of their short epochs
    eval_every_steps: int = 100
    target_pixel_error: float = 8.0  # the HULC++ paper's figures as targets, which scale the two errors in selection_score
    target_depth_error_m: float = 0.03
    seed: int = 0
    model: AffordanceConfig = field(default_factory=AffordanceConfig)
