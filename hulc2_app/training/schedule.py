"""How far a run is and the learning rate there: steps done or wall-clock budget used, cosine decay."""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np


def cosine_lr(peak: float, floor: float, progress: float) -> float:
    """Cosine decay from peak to peak * floor as progress (0..1, clamped) goes to 1, the usual schedule for a
    fixed budget: large steps early, small ones while the last epochs settle."""
    shape = 0.5 * (1.0 + np.cos(np.pi * min(max(progress, 0.0), 1.0)))
    return peak * (floor + (1.0 - floor) * shape)


class Budget:
    """A run's clock: its steps and, with a minutes budget, the time it may take; started when built."""

    def __init__(self, total_steps: int, minutes: float | None, clock: Callable[[], float] = time.perf_counter) -> None:
        self.total_steps = total_steps
        self.seconds = None if minutes is None else minutes * 60
        self.clock = clock
        self.started = clock()

    @property
    def elapsed_s(self) -> float:
        return self.clock() - self.started

    def progress(self, step: int) -> float:
        """Share of the run done after `step` steps: of the steps, or of the time if that is further."""
        share = step / self.total_steps
        return share if self.seconds is None else max(share, self.elapsed_s / self.seconds)

    def would_overrun(self, more_s: float) -> bool:
        """Whether another `more_s` seconds of work would end past the budget (never without one)."""
        return self.seconds is not None and self.elapsed_s + more_s > self.seconds
