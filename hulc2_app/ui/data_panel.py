"""The Train tab's data panel: what a recordings folder holds for training, against what training needs.

Recordings and frames (the finished files in the folder), annotated windows against CALVIN's share (about one
window per hundred frames), and the affordance labels per task from the labels file, so a user sees which
tasks are ready to train and which are not. DataFacts reads the files (each only when it changed);
data_markdown says it in a compact table.
"""

from __future__ import annotations

import collections
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hulc2_app.annotate.store import AnnotationStore
from hulc2_app.config import DATA, FOLDERS
from hulc2_app.files import file_key
from hulc2_app.record.schemas import FINAL_SUFFIX
from hulc2_app.record.summary import RecordingSummary, inspect
from hulc2_app.untrusted import markdown_text
from hulc2_app.wording import duration, percent, plural

COVERAGE_TARGET = DATA.annotate_fraction  # annotated windows per frame: CALVIN's "1%"
# a task with fewer labelled frames than one interaction labels (its horizon) has too few to learn where it acts
FEW_LABELS = DATA.label_horizon


def coverage_of_target(windows: int, frames: int) -> float:
    """Annotated windows per frame as a share of CALVIN's 1% (1.0: reached; more is over it)."""
    return windows / frames / COVERAGE_TARGET if frames else 0.0


@dataclass(frozen=True)
class DataSummary:
    """A recordings folder as training sees it."""

    folder: str
    recordings: int  # finished recordings that can be read
    frames: int
    seconds: float
    unreadable: tuple[str, ...]  # "file: why" for each finished recording that cannot be used
    windows_per_task: dict[str, int]  # annotated windows of the readable recordings ("(none)": no task named)
    labelled_per_task: dict[str, int] | None  # labelled frames per task in the labels file; None: no file yet
    changed_since_labels: int  # windows saved or edited after the labels file was written

    @property
    def windows(self) -> int:
        return sum(self.windows_per_task.values())

    @property
    def labelled(self) -> int:
        return sum((self.labelled_per_task or {}).values())

    def missing(self) -> list[str]:
        """Annotated tasks without a single labelled frame (their windows teach the affordance model nothing)."""
        labelled = self.labelled_per_task or {}
        return [task for task in self.windows_per_task if not labelled.get(task)]

    def few(self) -> list[str]:
        """Annotated tasks with some labelled frames but fewer than FEW_LABELS."""
        labelled = self.labelled_per_task or {}
        return [task for task in self.windows_per_task if 0 < labelled.get(task, 0) < FEW_LABELS]


class DataFacts:
    """Reads a recordings folder, its annotation store and its labels file into a DataSummary; a file is read
    again only when its size or time changed (the watch asks about once a second)."""

    def __init__(self, recordings_dir: str | Path, store: AnnotationStore) -> None:
        self.recordings_dir = Path(recordings_dir)
        self.store = store
        self._inspected: dict[str, tuple[tuple, RecordingSummary]] = {}
        self._labels: tuple[tuple, tuple[np.ndarray, np.ndarray]] | None = None

    def summary(self) -> DataSummary:
        readable, unreadable = [], []
        for path in sorted(self.recordings_dir.glob(f"*{FINAL_SUFFIX}")):
            summary = self._inspect(path)
            if summary is None:
                continue  # gone since the listing
            if summary.damaged or not summary.recording_id:
                unreadable.append(f"{path.name}: {summary.problem or 'not a recording of this app'}")
            else:
                readable.append(summary)
        ids = {s.recording_id for s in readable}
        windows = [w for w in self.store.windows() if w.recording_id in ids]
        per_task = collections.Counter(w.task or "(none)" for w in windows)
        labels_path = FOLDERS.labels_path(self.recordings_dir)
        labelled, changed = None, 0
        tasks = self._read_labels(labels_path)
        if tasks is not None:
            recording_ids, task_names = tasks
            labelled = dict(collections.Counter(t or "(none)" for r, t in zip(recording_ids, task_names, strict=True)
                                                if r in ids))
            written = labels_path.stat().st_mtime
            changed = sum(w.updated > written for w in windows)
        return DataSummary(str(self.recordings_dir), len(readable), sum(s.frames for s in readable),
                           sum(s.duration_s for s in readable), tuple(unreadable),
                           dict(sorted(per_task.items())), labelled, changed)

    def _inspect(self, path: Path) -> RecordingSummary | None:
        key = file_key(path)
        if not key:
            return None
        entry = self._inspected.get(path.name)
        if entry is None or entry[0] != key:
            entry = self._inspected[path.name] = (key, inspect(path))  # the summary only: no chunk is read
        return entry[1]

    def _read_labels(self, path: Path) -> tuple[np.ndarray, np.ndarray] | None:
        """The labels file's recording id and task per row, None without a readable file of ours (as if there
        were none)."""
        key = file_key(path)
        if not key:
            return None
        if self._labels is None or self._labels[0] != key:
            try:
                with np.load(path) as data:
                    ids, tasks = data["recording_id"], data["task"]
            except Exception:  # noqa: BLE001 - numpy's reader fails in many ways on a file that is not an .npz of
                # ours (OSError, ValueError, KeyError, EOFError: empty, BadZipFile: cut short, TypeError: an .npy)
                return None
            if ids.ndim != 1 or ids.shape != tasks.shape:
                return None  # rows that do not pair up
            self._labels = (key, (ids, tasks))
        return self._labels[1]


def data_markdown(data: DataSummary) -> str:
    """The panel: a line of totals, what is ready and what is missing, and windows and labels per task (file
    names, problems and task names as text: they come from the folder, the store and the labels file)."""
    lines = [f"{plural(data.recordings, 'recording')} · {data.frames} frames ({duration(data.seconds)}) · "
             f"{plural(data.windows, 'window')} annotated, "
             f"{percent(coverage_of_target(data.windows, data.frames))} of CALVIN's 1% of frames"]
    if data.unreadable:
        lines.append(f"Not used ({len(data.unreadable)}): " + "; ".join(map(markdown_text, data.unreadable)))
    if not data.windows:
        lines.append("Nothing to train on yet: **Auto-annotate** (or annotate in the Recordings tab).")
        return "\n\n".join(lines)
    if data.labelled_per_task is None:
        lines.append("No affordance labels yet: **Extract labels**.")
    else:
        labelled = [t for t in data.windows_per_task if data.labelled_per_task.get(t)]
        verb = "has" if len(labelled) == 1 else "have"
        line = f"**Ready: {len(labelled)} of {plural(len(data.windows_per_task), 'annotated task')} {verb} labels**"
        if data.missing():
            line += "; missing: " + ", ".join(map(markdown_text, data.missing()))
        if data.few():
            line += f"; few (under {FEW_LABELS} frames): " + ", ".join(map(markdown_text, data.few()))
        lines.append(line + f" · {plural(data.labelled, 'labelled frame')}")
        if data.changed_since_labels:
            lines.append(f"{plural(data.changed_since_labels, 'window')} changed since the labels were extracted: "
                         "**Extract labels** again.")
    rows = ["| task | windows | labelled frames |", "|---|---:|---:|"]
    for task, count in data.windows_per_task.items():
        frames = (data.labelled_per_task or {}).get(task, 0)
        flag = "" if data.labelled_per_task is None else (" **none**" if not frames else
                                                          " **few**" if frames < FEW_LABELS else "")
        rows.append(f"| {markdown_text(task)} | {count} | {frames if data.labelled_per_task is not None else '-'}{flag} |")
    return "\n\n".join(lines) + "\n\n" + "\n".join(rows)
