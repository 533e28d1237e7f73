"""A training run's folder (models/<run>/): config.json, metrics.jsonl, metrics.json and the best weights.

config.json holds what the run is (its settings and seed, written first), metrics.jsonl one line per
evaluation (appended and flushed as they come, for the Train tab's plots; a line cut by a crash ends
the history), metrics.json the evaluation whose weights are kept, and model.pt those weights. Whole
files are written to a temporary name, flushed to disk and renamed into place, so a run killed
mid-write (Cancel is a SIGTERM) leaves the previous version, never a half file.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

CONFIG, HISTORY, BEST, WEIGHTS = "config.json", "metrics.jsonl", "metrics.json", "model.pt"
FILES = (CONFIG, WEIGHTS, BEST, HISTORY)


def write_atomically(path: str | Path, write: Callable[[IO[bytes]], None]) -> None:
    """Write a file through `write(binary file)` so that the path holds the old content or the whole new one."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        write(f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def write_json(path: str | Path, value: Any) -> None:
    """A JSON file written atomically (write_atomically)."""
    write_atomically(path, lambda f: f.write(json.dumps(value, indent=2).encode()))


def read_json(path: str | Path) -> dict | None:
    """A JSON object file's content; None if it is missing, unreadable or not an object."""
    try:
        value = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError, UnicodeDecodeError):
        return None
    return value if isinstance(value, dict) else None


def read_run_config(folder: str | Path, kind: str, format_version: int, error: type[Exception], what: str) -> dict:
    """A run folder's config.json, checked to hold a model of this kind and format version, with its
    weights beside it; `error` (a Hulc2Error) with what to do otherwise. what: the model in words."""
    folder = Path(folder)
    if not (folder / CONFIG).is_file() or not (folder / WEIGHTS).is_file():
        raise error(f"{folder} is not a {what} checkpoint (needs {CONFIG} and {WEIGHTS}); train the {what} first or "
                    "choose its run folder")
    try:
        meta = json.loads((folder / CONFIG).read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise error(f"{folder / CONFIG} is not valid JSON ({exc}); train the {what} again") from None
    if not isinstance(meta, dict) or meta.get("kind") != kind:
        found = meta.get("kind") if isinstance(meta, dict) else None
        raise error(f"{folder} holds a model of kind {found!r}, not a {what}; choose its run folder")
    if meta.get("format_version") != format_version:
        raise error(f"{folder} was written by another version (format {meta.get('format_version')!r}, this app reads "
                    f"{format_version}); train the {what} again")
    return meta


def read_history(path: str | Path) -> list[dict]:
    """Every evaluation in a metrics.jsonl, up to a line a crash cut short."""
    history = []
    try:
        lines = Path(path).read_text().splitlines()
    except (OSError, UnicodeDecodeError):
        return history
    for line in lines:
        try:
            history.append(json.loads(line))
        except json.JSONDecodeError:
            break
    return history


class RunFolder:
    """Writes one run's folder; the process that trains (rank 0 under torchrun) is its only writer."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.mkdir(parents=True, exist_ok=True)
        self.weights = self.path / WEIGHTS
        self._history = open(self.path / HISTORY, "w")  # a new run starts a new history
        self.best: dict = {}  # the kept evaluation

    def write_config(self, config: dict) -> None:
        write_json(self.path / CONFIG, config)

    def add_evaluation(self, metrics: dict) -> None:
        """Append one evaluation to metrics.jsonl, flushed so the Train tab sees it now."""
        self._history.write(json.dumps(metrics) + "\n")
        self._history.flush()

    def keep(self, metrics: dict, save_weights: Callable[[Path], None]) -> None:
        """Make this evaluation the kept one: its weights (save_weights(path) must write them atomically),
        then metrics.json."""
        save_weights(self.weights)
        write_json(self.path / BEST, metrics)
        self.best = metrics

    def evaluated(self, metrics: dict, score: str, save_weights: Callable[[Path], None]) -> bool:
        """Record an evaluation, and keep its weights if its `score` is the lowest so far (then True): model
        selection as every trainer does it."""
        self.add_evaluation(metrics)
        if self.best and metrics[score] >= self.best[score]:
            return False
        self.keep(metrics, save_weights)
        return True

    def close(self) -> None:
        self._history.close()
