"""A training run's folder (models/<run>/): config.json, metrics.jsonl, metrics.json and the best weights.

config.json holds what the run is (its settings and seed, written first), metrics.jsonl one line per
evaluation (appended and flushed as they come, for the Train tab's plots; a line cut by a crash ends
the history), metrics.json the evaluation whose weights are kept, and model.pt those weights. Whole
files are written to a temporary name, flushed to disk and renamed into place, so a run killed
mid-write (Cancel is a SIGTERM) leaves the previous version, never a half file.

The models folder holds the runs of every model kind side by side; RunKind lists one kind's runs (each checked
by that kind's loader: a broken one is listed with why, never chosen) and keeps the one the app uses under the
kind's key in models/active.json, next to the other kinds' choices.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

CONFIG, HISTORY, BEST, WEIGHTS = "config.json", "metrics.jsonl", "metrics.json", "model.pt"
FILES = (CONFIG, WEIGHTS, BEST, HISTORY)
ACTIVE_FILE = "active.json"  # in the models folder: {kind: the name of the run the app uses}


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
    weights beside it; `error` (a Hulc2Error) with what to do otherwise. what: the model in words ("affordance
    model"; a checkpoint is named by its kind: "an affordance checkpoint")."""
    folder = Path(folder)
    if not (folder / CONFIG).is_file() or not (folder / WEIGHTS).is_file():
        raise error(f"{folder} is not {_a(kind.replace('_', ' '))} checkpoint (needs {CONFIG} and {WEIGHTS}); train "
                    f"the {what} first or choose its run folder")
    try:
        meta = json.loads((folder / CONFIG).read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise error(f"{folder / CONFIG} is not valid JSON ({exc}); train the {what} again") from None
    if not isinstance(meta, dict):
        raise error(f"{folder / CONFIG} holds no settings object; train the {what} again")
    if "kind" not in meta:  # written before run folders said their kind
        raise error(f"{folder} was written by an older version (its {CONFIG} names no model kind); train the {what} "
                    f"again")
    if meta["kind"] != kind:
        raise error(f"{folder} holds a model of kind {meta['kind']!r}, not {_a(what)}; choose its run folder")
    if meta.get("format_version") != format_version:
        raise error(f"{folder} was written by another version (format {meta.get('format_version')!r}, this app reads "
                    f"{format_version}); train the {what} again")
    return meta


def _a(words: str) -> str:
    return f"{'an' if words[0] in 'aeiou' else 'a'} {words}"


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


@dataclass(frozen=True)
class Run:
    """One run folder of a model kind, as the models folder lists it."""

    name: str
    path: Path
    modified: float
    best: dict | None  # the kept evaluation (metrics.json)
    history: list[dict] = field(default_factory=list)  # every evaluation (metrics.jsonl)
    problem: str | None = None  # why it cannot be used, if it cannot
    summary: str | None = None  # the kept evaluation in the kind's words ("3.1 px  2.0 cm")

    @property
    def usable(self) -> bool:
        return self.problem is None

    @property
    def label(self) -> str:
        """The run as a list shows it: its name and its kept evaluation in the kind's words."""
        if self.problem is not None:
            return f"{self.name}  (unusable)"
        if self.summary is None:
            return f"{self.name}  (no evaluation)"
        return f"{self.name}  {self.summary}"


@dataclass(frozen=True)
class RunKind:
    """How the runs of one model kind are found in a models folder, checked and chosen. name: config.json's
    "kind" and the key in active.json; check(folder) raises `error` (a Hulc2Error) for a run that cannot be
    used; figures(best) says a kept evaluation in words; score: the kept evaluation's figure to rank runs by
    (lower is better); untagged: a config.json without a kind is this kind's (runs written before there
    were kinds)."""

    name: str
    check: Callable[[Path], object]
    error: type[Exception]
    figures: Callable[[dict], str]
    score: str
    untagged: bool = False

    def read(self, folder: str | Path) -> Run:
        folder = Path(folder)
        problem = None
        try:
            self.check(folder)  # a run that cannot be loaded is listed as broken and never becomes active
        except self.error as exc:
            problem = str(exc)
        config = folder / CONFIG
        modified = config.stat().st_mtime if config.exists() else folder.stat().st_mtime
        best = read_json(folder / BEST)
        return Run(folder.name, folder, modified, best, read_history(folder / HISTORY), problem,
                   self.figures(best) if best else None)

    def owns(self, folder: Path) -> bool:
        """Whether a folder is a run of this kind (it has a config.json that says so)."""
        if not (folder / CONFIG).exists():
            return False
        kind = (read_json(folder / CONFIG) or {}).get("kind")
        return kind == self.name or (kind is None and self.untagged)

    def runs(self, models_dir: str | Path) -> list[Run]:
        """Every run of this kind in the models folder, newest first."""
        models_dir = Path(models_dir)
        if not models_dir.is_dir():
            return []
        runs = [self.read(p) for p in models_dir.iterdir() if p.is_dir() and self.owns(p)]
        return sorted(runs, key=lambda r: r.modified, reverse=True)

    def active(self, models_dir: str | Path, runs: list[Run] | None = None) -> Run | None:
        """The run active.json names for this kind if it is usable; else the usable run with the best kept
        evaluation (a new run never takes over from a better one unless the user chooses it), the newest
        first among equals and before runs never evaluated; else None. `runs` is runs(models_dir) when the
        caller has it already."""
        models_dir = Path(models_dir)
        chosen = (read_json(models_dir / ACTIVE_FILE) or {}).get(self.name)
        usable = [r for r in (self.runs(models_dir) if runs is None else runs) if r.usable]
        named = next((r for r in usable if r.name == chosen), None)
        if named is not None or not usable:
            return named
        return min(usable, key=self._rank)  # min is stable: the newest of equals (runs are newest first)

    def _rank(self, run: Run) -> tuple[int, float]:
        value = (run.best or {}).get(self.score)
        return (0, float(value)) if isinstance(value, (int, float)) and math.isfinite(value) else (1, 0.0)

    def set_active(self, models_dir: str | Path, name: str) -> Run:
        """Make a run the one the app uses for this kind, keeping the other kinds' choices; `error` for a run
        that is missing, of another kind or cannot be loaded (the previous choice stays)."""
        models_dir = Path(models_dir)
        folder = models_dir / name
        if not folder.is_dir() or not self.owns(folder):
            raise self.error(f"no run called {name!r} among the {self.name} runs in {models_dir}")
        run = self.read(folder)
        if run.problem is not None:
            raise self.error(run.problem)
        write_json(models_dir / ACTIVE_FILE, {**(read_json(models_dir / ACTIVE_FILE) or {}), self.name: name})
        return run
