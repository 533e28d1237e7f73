"""The progress lines of a training run: one JSON object a line, `{"event": "step" | "eval" | "phase", ...}`.
A phase says what the run is doing between steps (extracting labels, rendering, validating), so a progress bar
is never silent for minutes.

`train <model> --json` prints them on stderr; the Train tab's job runner reads them back from the child
process with parse_event, and any other line is log text. One writer and one reader, so the two ends
agree on the format.
"""

from __future__ import annotations

import json
from typing import TextIO

STEP, EVAL, PHASE = "step", "eval", "phase"


class EventLog:
    """Writes a run's events to a stream, flushed per line; with no stream (ranks other than 0) it is silent."""

    def __init__(self, stream: TextIO | None) -> None:
        self.stream = stream

    def step(self, step: int, total: int, epoch: int, progress: float, elapsed_s: float, **losses: float) -> None:
        """After an optimiser step: its losses and how far the run is (progress 0..1 of steps or budget)."""
        self._write({"event": STEP, "step": step, "total": total, "epoch": epoch, **losses,
                     "elapsed_s": elapsed_s, "progress": progress})

    def evaluation(self, metrics: dict) -> None:
        """After a validation pass: its metrics (epoch, train_loss, elapsed_s and the model's errors)."""
        self._write({"event": EVAL, **metrics})

    def phase(self, text: str, done: float | None = None) -> None:
        """What the run does now besides steps ("rendering the arm-away frames"), and how far (0..1) if known."""
        self._write({"event": PHASE, "text": text, "done": done})

    def _write(self, event: dict) -> None:
        if self.stream is not None:
            print(json.dumps(event), file=self.stream, flush=True)


def parse_event(line: str) -> dict | None:
    """The event a progress line holds; None for any other line (log text, a warning, a traceback)."""
    try:
        event = json.loads(line)
    except json.JSONDecodeError:
        return None
    return event if isinstance(event, dict) and event.get("event") in (STEP, EVAL, PHASE) else None
