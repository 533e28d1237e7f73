"""Training on several processes under torchrun (DDP), and the one-process case as its rank 0 of 1.

torchrun starts one process per GPU (or several on a CPU) with RANK, WORLD_SIZE and LOCAL_RANK set;
each joins the process group (NCCL on CUDA, gloo on the CPU), wraps the model in DDP, which averages
the gradients of every step, and takes its strided share of each batch. Rank 0 draws the epoch's
order and decides when to stop; only it validates and writes the run folder and the progress lines.
Without torchrun nothing here talks to other processes: the model is not wrapped and every helper is
the identity. Launch: `torchrun --nproc-per-node N -m hulc2_app.cli train affordance ...`.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator, Mapping
from dataclasses import dataclass

import numpy as np
import torch
from torch import distributed as dist
from torch import nn

from hulc2_app.training.device import choose_device


@dataclass(frozen=True)
class Runtime:
    """This process's device and its place among the training processes (rank 0 of 1 without torchrun)."""

    device: torch.device
    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    distributed: bool = False  # in a process group (started by torchrun)

    @property
    def is_main(self) -> bool:
        """The process that validates and writes the run folder and the progress lines."""
        return self.rank == 0

    def rows(self) -> slice:
        """This process's share of a batch: every world_size-th row from its rank."""
        return slice(self.rank, None, self.world_size)

    def wrap(self, module: nn.Module) -> nn.Module:
        """The module on this device, in DDP when distributed (call it, not the module, in training steps)."""
        module = module.to(self.device)
        if not self.distributed:
            return module
        return nn.parallel.DistributedDataParallel(module, device_ids=[self.device.index] if self.device.type == "cuda"
                                                   else None)

    def shared(self, array: np.ndarray) -> np.ndarray:
        """Rank 0's array (the same shape and dtype on every rank), so all ranks follow one epoch order."""
        if not self.distributed:
            return array
        tensor = torch.from_numpy(np.ascontiguousarray(array)).to(self.device)
        dist.broadcast(tensor, src=0)
        return tensor.cpu().numpy()

    def agree(self, flag: bool) -> bool:
        """Rank 0's decision (e.g. to stop at the time budget, measured on its clock), taken by every rank."""
        return bool(self.shared(np.array([flag], np.int64))[0])

    @contextlib.contextmanager
    def main_first(self) -> Iterator[None]:
        """Rank 0 runs the block first (building caches), the other ranks after it (reading them)."""
        if self.distributed and not self.is_main:
            dist.barrier()
        yield
        if self.distributed and self.is_main:
            dist.barrier()


@contextlib.contextmanager
def training_runtime(device: str = "auto", env: Mapping[str, str] = os.environ) -> Iterator[Runtime]:
    """This process's Runtime: the device chosen (training/device.py) and, when torchrun started it (WORLD_SIZE
    set), the process group joined for the block and left after it."""
    if "WORLD_SIZE" not in env:
        yield Runtime(choose_device(device))
        return
    rank, world_size, local_rank = int(env["RANK"]), int(env["WORLD_SIZE"]), int(env.get("LOCAL_RANK", 0))
    chosen = choose_device(device, local_rank)
    if chosen.type == "cuda":
        torch.cuda.set_device(chosen)
    dist.init_process_group("nccl" if chosen.type == "cuda" else "gloo", rank=rank, world_size=world_size)
    try:
        yield Runtime(chosen, rank, world_size, local_rank, distributed=True)
    finally:
        dist.destroy_process_group()
