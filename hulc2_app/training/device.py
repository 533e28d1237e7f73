"""Where a run trains (CUDA when present, else the CPU, or what the user asked for) and its seeding.

Torch is imported when a device is chosen, not with the module: the configs name DEVICES and stay
torch-free.
"""

from __future__ import annotations

import random
from typing import TYPE_CHECKING

import numpy as np

from hulc2_app.errors import Hulc2Error

if TYPE_CHECKING:
    import torch

DEVICES = ("auto", "cpu", "cuda")


class DeviceError(Hulc2Error, RuntimeError):
    """The device asked for is not on this machine."""


def choose_device(request: str = "auto", local_rank: int = 0) -> torch.device:
    """The device to train on: "auto" is CUDA when torch sees a GPU and the CPU otherwise, "cpu" the CPU,
    "cuda" the GPU (DeviceError without one). On CUDA a process takes the GPU of its local rank (one GPU
    per process under torchrun)."""
    import torch

    if request not in DEVICES:
        raise DeviceError(f"unknown device {request!r}; choose one of {', '.join(DEVICES)}")
    if request == "cpu" or (request == "auto" and not torch.cuda.is_available()):
        return torch.device("cpu")
    if not torch.cuda.is_available():
        raise DeviceError("CUDA was asked for but torch sees no GPU here (or it is a CPU-only build of torch); "
                          "train on the CPU instead")
    return torch.device("cuda", local_rank)


def seed_everything(seed: int) -> None:
    """Seed Python's, numpy's and torch's global generators (torch's on every GPU too), so a run's initial
    weights and any library randomness repeat; the training's own draws use generators seeded from it."""
    import torch

    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)
