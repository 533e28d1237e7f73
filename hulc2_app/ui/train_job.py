"""A training run as a child process (`hulc2-app train <kind> --json`), followed through its output.

A child process keeps the app responsive (training wants both cores and would hold the GIL) and a
crash in training cannot take the UI down. The child prints its progress lines (training/events.py) on
stderr and its result on stdout; anything else on stderr is log text, and the last of it is the error
when the child fails. Cancelling terminates it; the best checkpoint written so far stays usable.

What differs between models is their ModelKind (hulc2_app/model_kinds.py MODEL_KINDS): its command, its settings
(the config dataclasses whose fields make the command's flags and the Train tab's form) and the validation errors it
reports.
"""

from __future__ import annotations

import collections
import json
import os
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hulc2_app.model_kinds import MODEL_KINDS
from hulc2_app.training.events import EVAL, PHASE, STEP, parse_event
from hulc2_app.training.settings import ConfigError, to_argv

NICENESS = 10  # the sim loop and the browser stay smooth while training runs
MAX_LOSS_POINTS = 2000  # plotted training losses (older ones are thinned)


@dataclass(frozen=True)
class TrainOptions:
    """A run to start: the model kind, its data and run folder, and its settings by field name (the rest
    at their defaults); checked when built (ConfigError), as the command line would check them."""

    recordings: str
    out: str
    kind: str = "affordance"
    settings: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.kind not in MODEL_KINDS:
            raise ConfigError(f"no model kind {self.kind!r}; there are: {', '.join(MODEL_KINDS)}")
        MODEL_KINDS[self.kind].build(self.settings)

    def argv(self) -> list[str]:
        kind = MODEL_KINDS[self.kind]
        return [sys.executable, "-m", "hulc2_app.cli", "train", kind.command, "--json", "--recordings", self.recordings,
                "--out", self.out, *to_argv(self.settings, *kind.configs)]


class TrainingJob:
    """One child training process and what it has reported; `state` is running/done/failed/cancelled."""

    def __init__(self, options: TrainOptions, on_change: Callable[[TrainingJob], None] | None = None) -> None:
        self.options = options
        self.kind = MODEL_KINDS[options.kind]
        self.on_change = on_change
        self.name = Path(options.out).name
        self.state = "running"
        self.progress = 0.0
        self.phase: str | None = "starting"  # what the child does between steps (preparing, validating)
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
        event = parse_event(line)
        if event is None:
            if line.strip():
                self.log.append(line)
            return
        if event["event"] == PHASE:
            done = event.get("done")
            self.phase = str(event.get("text", "")) + (f" ({100 * done:.0f}%)" if isinstance(done, int | float) else "")
            self._changed()
        elif event["event"] == STEP:
            self.phase = None
            self.losses.append((event["step"], event["loss"]))
            if len(self.losses) > MAX_LOSS_POINTS:
                self.losses = self.losses[::2]
            self.progress = min(event["progress"], 0.99)  # 100% only when the child has finished and saved
            if event["step"] % 10 == 0:
                self._changed()
        elif event["event"] == EVAL:
            self.phase = None
            self.evals.append(event)
            self.log.append(self.kind.describe(event))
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
