"""What every training loop does around its own step: the learning rate's schedule, and each validation's
tail (timed, the best weights kept, the evaluation line written) with the budget's say on stopping.

The trainers keep their loops (the affordance model's epochs, the policy's and the gripper encoder's steps)
and their batches; what they share is here, so a change to model selection or the budget is made once.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import torch

from hulc2_app.training.checkpoint import save_weights
from hulc2_app.training.distributed import Runtime
from hulc2_app.training.events import EventLog
from hulc2_app.training.run_folder import RunFolder
from hulc2_app.training.schedule import Budget, cosine_lr


def set_lr(optimiser: torch.optim.Optimizer, peak: float, floor: float, progress: float) -> float:
    """Put every parameter group on the cosine schedule at `progress` (times the group's lr_scale, 1 without
    one); returns the schedule's learning rate."""
    lr = cosine_lr(peak, floor, progress)
    for group in optimiser.param_groups:
        group["lr"] = lr * group.get("lr_scale", 1.0)
    return lr


class Validations:
    """A run's validations: each timed, written to the run folder and the progress lines, and its weights kept
    when its `score` is the lowest so far. run: None on the ranks other than 0, which do not validate."""

    def __init__(self, run: RunFolder | None, events: EventLog, budget: Budget, model: torch.nn.Module,
                 score: str) -> None:
        self.run, self.events, self.budget, self.model, self.score = run, events, budget, model, score
        self.last_s = 0.0  # how long the last validation took: the budget keeps room for the next

    def would_overrun(self, runtime: Runtime, more_s: float) -> bool:
        """Whether `more_s` more seconds of training and a validation would end past the budget; every rank
        must ask, rank 0 decides."""
        return runtime.agree(self.budget.would_overrun(more_s + self.last_s))

    def __call__(self, progress: dict, validate: Callable[[], dict],
                 score: Callable[[dict], float] | None = None) -> None:
        """Validate and record it: `progress` (epoch, step, train_loss) and validate()'s figures, the time so
        far, and, when given, score(those) as the figure to keep the weights by."""
        if self.run is None:
            return
        self.events.phase("validating")
        started = time.perf_counter()
        metrics = {**progress, **validate(), "elapsed_s": self.budget.elapsed_s}
        self.last_s = time.perf_counter() - started
        if score is not None:
            metrics[self.score] = score(metrics)
        self.run.evaluated(metrics, self.score, lambda path: save_weights(self.model, path))
        self.events.evaluation(metrics)
