"""A training run as a child process (`hulc2-app train affordance --json`), followed through its output.

A child process keeps the app responsive (training wants both cores and would hold the GIL) and a
crash in training cannot take the UI down. The child prints one JSON line per step and per evaluation
on stderr and its result on stdout; anything else on stderr is log text, and the last of it is the
error when the child fails. Cancelling terminates it; the best checkpoint written so far stays usable.
"""

from __future__ import annotations

import collections
import json
import os
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from hulc2_app.affordance.config import AffordanceConfig, TrainConfig

NICENESS = 10  # the sim loop and the browser stay smooth while training runs
MAX_LOSS_POINTS = 2000  # plotted training losses (older ones are thinned)


@dataclass(frozen=True)
class TrainOptions:
    """The Train tab's form; the same flags as `hulc2-app train affordance`."""

    recordings: str
    out: str
    data_fraction: float = TrainConfig.data_fraction
    epochs: int = TrainConfig.epochs
    minutes: float | None = None
    val_fraction: float = TrainConfig.val_fraction
    size: int = AffordanceConfig.image_size
    width: int = AffordanceConfig.width
    batch: int = TrainConfig.batch_size
    seed: int = TrainConfig.seed

    def argv(self) -> list[str]:
        args = [sys.executable, "-m", "hulc2_app.cli", "train", "affordance", "--json",
                "--recordings", self.recordings, "--out", self.out]
        for flag, value in (("--data-fraction", self.data_fraction), ("--epochs", self.epochs),
                            ("--val-fraction", self.val_fraction), ("--size", self.size), ("--width", self.width),
                            ("--batch", self.batch), ("--seed", self.seed)):
            args += [flag, str(value)]
        if self.minutes:
            args += ["--minutes", str(self.minutes)]
        return args


def progress_of(event: dict, minutes: float | None) -> float:
    """Share done after a step event: steps over all steps, or time over the budget if that is ahead."""
    share = event["step"] / max(event["total"], 1)
    if minutes:
        share = max(share, event["elapsed_s"] / (60.0 * minutes))
    return min(share, 0.99)  # 100% only when the child has finished and saved


class TrainingJob:
    """One child training process and what it has reported; `state` is running/done/failed/cancelled."""

    def __init__(self, options: TrainOptions, on_change: Callable[[TrainingJob], None] | None = None) -> None:
        self.options = options
        self.on_change = on_change
        self.name = Path(options.out).name
        self.state = "running"
        self.progress = 0.0
        self.losses: list[tuple[int, float]] = []
        self.evals: list[dict] = []
        self.log: collections.deque[str] = collections.deque(maxlen=200)
        self.error: str | None = None
        self.result: dict | None = None
        self.started = time.time()
        self._cancelled = False
        env = dict(os.environ, PYTHONUNBUFFERED="1", TQDM_DISABLE="1")  # no progress-bar noise in the log
        self._process = subprocess.Popen(options.argv(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                         env=env, start_new_session=True)
        try:
            os.setpriority(os.PRIO_PROCESS, self._process.pid, NICENESS)
        except OSError:
            pass  # not allowed here: it runs at normal priority
        self._stdout: list[str] = []
        self._readers = [threading.Thread(target=self._read_stderr, daemon=True),
                         threading.Thread(target=lambda: self._stdout.extend(self._process.stdout), daemon=True)]
        for reader in self._readers:
            reader.start()
        self._waiter = threading.Thread(target=self._wait, daemon=True)
        self._waiter.start()

    @property
    def running(self) -> bool:
        return self.state == "running"

    def cancel(self) -> None:
        """Stop the child (SIGTERM, then SIGKILL after 5 s)."""
        if not self.running:
            return
        self._cancelled = True
        self._process.terminate()
        try:
            self._process.wait(timeout=5)
        except subprocess.TimeoutExpired:
            self._process.kill()

    def wait(self, timeout: float | None = None) -> str:
        self._waiter.join(timeout)
        return self.state

    def _changed(self) -> None:
        if self.on_change is not None:
            self.on_change(self)

    def _read_stderr(self) -> None:
        for line in self._process.stderr:
            self._take(line.rstrip("\n"))

    def _take(self, line: str) -> None:
        try:
            event = json.loads(line)
        except json.JSONDecodeError:
            event = None
        if not isinstance(event, dict) or "event" not in event:
            if line.strip():
                self.log.append(line)
            return
        if event["event"] == "step":
            self.losses.append((event["step"], event["loss"]))
            if len(self.losses) > MAX_LOSS_POINTS:
                self.losses = self.losses[::2]
            self.progress = progress_of(event, self.options.minutes)
            if event["step"] % 10 == 0:
                self._changed()
        elif event["event"] == "eval":
            self.evals.append(event)
            self.log.append(f"epoch {event['epoch']}: train loss {event['train_loss']:.3f}, "
                            f"validation {event['val_pixel_error']:.1f} px, "
                            f"{100 * event['val_depth_error_m']:.1f} cm ({event['elapsed_s']:.0f} s)")
            self._changed()

    def _wait(self) -> None:
        code = self._process.wait()
        for reader in self._readers:
            reader.join()
        if self._cancelled:
            self.state = "cancelled"
            self.log.append("cancelled; the best checkpoint so far is kept" if self.evals else "cancelled")
        elif code == 0:
            self.state, self.progress = "done", 1.0
            try:
                self.result = json.loads("".join(self._stdout))
            except json.JSONDecodeError:
                self.result = None
            self.log.append("finished")
        else:
            self.state = "failed"
            text = [line for line in self.log if line.strip()]
            self.error = text[-1] if text else f"training exited with code {code}"
            self.log.append(f"failed (exit code {code})")
        self._changed()
