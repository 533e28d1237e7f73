"""Auto-annotation: language windows over play, each ending where the oracle first sees a task done.

The oracle judges a window from the recorded MuJoCo states at its first and last frame (restored in a
physics-only environment), so teleop recordings are labelled the same way as scripted ones. How windows
are chosen, and why:

- A window starts at a random frame and ends at the first frame from which the oracle sees a task done
  since the start; none is taken if that is sooner than `window_range[0]` frames (the task was under
  way at the start) or nothing is done within `window_range[1]` frames. So a window ends the moment its
  task is done (what a rollout is judged on) and, whenever its start falls before the task began,
  covers the whole task from the arm's approach on: its length is the task's own, not a fixed size.
  The longest range is set by the slowest skill plus room to start before it.
- Each finished task (its end frame) gives at most one window, from the earliest of the random starts
  that led to it (the likeliest to hold the whole task), and the windows kept are chosen so that tasks
  with the fewest windows in the whole store come first: a 1% annotation covers every task, not mostly
  the frequent ones.
- A recording gets round(fraction x frames) windows in all: running again tops it up, it does not add
  the same share twice.

Kept windows get one of the task's training paraphrases; the held-out paraphrases stay unseen.
"""

from __future__ import annotations

import collections
import json
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TextIO

import numpy as np

from hulc2_app.annotate.rows import outside_problem
from hulc2_app.annotate.store import AnnotationError, AnnotationStore
from hulc2_app.config import DATA, SimConfig
from hulc2_app.record.reader import Recording
from hulc2_app.record.recorder import RecordingError
from hulc2_app.record.schemas import FINAL_SUFFIX
from hulc2_app.record.summary import RecordingSummary, inspect
from hulc2_app.wording import plural

CALVIN_FRACTION = DATA.annotate_fraction
WINDOW_RANGE = (24, 192)  # frames at 15 Hz: 1.6 s (a button press) to 12.8 s (the slowest skill with a lead-in)
# random starts drawn per window wanted: most give none (no task, or one under way), the rest leave room
# to choose the rarest tasks
OVERSAMPLE = 10
PROGRESS_EVERY = 200  # frames between progress reports while a recording's states are read
# how far a folder-wide job is (0..1) and what it is doing, for a progress bar (CLI and browser alike)
Progress = Callable[[float, str], None]
PROGRESS_EVENT = "progress"  # a progress line's "event" (`--json` writes them on stderr; the Train tab reads them)
# What reading one recording raises when its content is bad (metadata that is not a number or not JSON, a frame
# without a state): that file is skipped with why and the batch goes on. Bugs of the app's own raise other errors.
UNREADABLE = (RecordingError, ValueError, KeyError, OSError)


def no_progress(fraction: float, text: str) -> None:
    """The progress report of a caller that shows none."""


def progress_lines(stream: TextIO) -> Progress:
    """A Progress that writes one JSON line per report, {"event": "progress", "progress": share, "text": what}."""
    def write(fraction: float, text: str) -> None:
        print(json.dumps({"event": PROGRESS_EVENT, "progress": fraction, "text": text}), file=stream, flush=True)

    return write


def parse_progress(line: str) -> tuple[float, str] | None:
    """(share, what) of a progress line; None for any other line (a message, a warning, a traceback)."""
    try:
        event = json.loads(line)
    except json.JSONDecodeError:
        return None
    if not isinstance(event, dict) or event.get("event") != PROGRESS_EVENT:
        return None
    return float(event["progress"]), str(event["text"])


@dataclass
class AutoReport:
    recordings: int = 0
    frames: int = 0
    candidates: int = 0
    added: int = 0
    per_task: dict[str, int] = field(default_factory=dict)
    # "path: why" for each file not annotated: unreadable, a link out of the folder, another copy of a recording
    skipped: list[str] = field(default_factory=list)

    def to_dict(self) -> dict:
        return dict(self.__dict__)


def recording_files(directory: str | Path) -> tuple[list[Path], list[tuple[Path, str]]]:
    """The finished recordings in a folder, in name order, and (path, why) for each *.mcap there that is not a file
    of the folder: a symlink loop."""
    files, skipped = [], []
    for path in sorted(Path(directory).glob(f"*{FINAL_SUFFIX}")):
        problem = outside_problem(path, Path(directory))
        if problem is None:
            files.append(path)
        else:
            skipped.append((path, problem))
    return files, skipped


def scan(directory: str | Path, store: AnnotationStore) -> tuple[list[RecordingSummary], list[str]]:
    """Register every valid recording in the folder with the store; (valid summaries, "path: why" of the skipped).

    The store knows a recording by its id, so files that share one (a copy, a recovered file beside its original)
    are one recording: the one with the most frames (the first by name of equal ones) is registered and annotated,
    and the others are named as skipped. Registering each would move the id's path and frame count from file to
    file, and windows chosen on the longer one would not fit the shorter.
    """
    files, outside = recording_files(directory)
    skipped = [f"{path}: {problem}" for path, problem in outside]
    by_id: dict[str, list[RecordingSummary]] = collections.defaultdict(list)
    for path in files:
        summary = inspect(path)
        if summary.damaged or not summary.recording_id or summary.control_hz is None:
            skipped.append(f"{path}: {summary.problem or 'not a recording of this app (no id or control rate)'}")
            continue
        by_id[summary.recording_id].append(summary)
    valid = []
    for copies in by_id.values():
        kept = max(copies, key=lambda s: s.frames)  # max keeps the first of equals: files come in name order
        for other in copies:
            if other is not kept:
                skipped.append(f"{other.path}: the same recording (id {other.recording_id}) as {kept.path}, which is "
                               f"used instead ({plural(kept.frames, 'frame')}, this file {other.frames}); keep one "
                               "copy in the folder and move the other out")
        store.register_recording(kept.recording_id, kept.path, kept.frames, kept.control_hz)
        valid.append(kept)
    valid.sort(key=lambda s: s.path)
    return valid, skipped


def unreadable_reason(exc: Exception) -> str:
    """Why a recording could not be read, for the line that names it: a RecordingError says it in full, a parse error
    of its content is said to be one."""
    if isinstance(exc, RecordingError):
        return str(exc)
    if isinstance(exc, OSError):
        return f"cannot read it ({exc.strerror or exc})"
    return f"its content cannot be read ({type(exc).__name__}: {exc}); `hulc2-app info` shows what it holds"


def _snapshots(path: str, env, on_frame: Callable[[int], None] = lambda k: None) -> list:
    """The oracle's view (symbolic.Snapshot) of every frame of a recording, from its recorded states (on_frame(k)
    every PROGRESS_EVERY frames)."""
    from hulc2_app.tasks.symbolic import snapshot

    snapshots = []
    with Recording(path) as recording:
        for k, frame in enumerate(recording.iter_frames(images=False)):
            env.set_state(frame["state"])
            snapshots.append(snapshot(env))
            if k % PROGRESS_EVERY == 0:
                on_frame(k)
    return snapshots


def _candidates(snapshots: list, jumps: list[int], count: int, window_range: tuple[int, int],
                rng: np.random.Generator) -> list[tuple[int, int, str]]:
    """(start, end, task) windows from random starts, each ending where a task is first seen done; one per
    (task, end frame), from the earliest start that led to it, none across a stretch of lost frames."""
    from hulc2_app.tasks.oracle import detect

    lo, hi = window_range
    frames = len(snapshots)
    found: dict[tuple[str, int], tuple[int, int, str]] = {}
    for start in rng.integers(0, frames - lo, size=count):
        start = int(start)
        stop = min(frames - 1, start + hi - 1, *(j for j in jumps if j >= start))  # a window ends before a gap
        for end in range(start + 1, stop + 1):
            done = detect(snapshots[start], snapshots[end])
            if done:
                if end - start + 1 >= lo:  # shorter: the task was under way at the start
                    task = done[int(rng.integers(len(done)))]
                    if (task, end) not in found or start < found[task, end][0]:
                        found[task, end] = (start, end, task)  # the earliest start: most likely before the task
                break
    return list(found.values())


def _rarest_first(candidates: list[tuple[int, int, str]], wanted: int, counts: collections.Counter[str],
                  rng: np.random.Generator) -> list[tuple[int, int, str]]:
    """Up to wanted candidates, each time one of the task with the fewest windows so far (counts is updated)."""
    by_task: dict[str, list] = collections.defaultdict(list)
    for index in rng.permutation(len(candidates)):
        by_task[candidates[index][2]].append(candidates[index])
    chosen = []
    while len(chosen) < wanted and by_task:
        fewest = min(counts[task] for task in by_task)
        tasks = sorted(task for task in by_task if counts[task] == fewest)
        task = tasks[int(rng.integers(len(tasks)))]
        chosen.append(by_task[task].pop())
        counts[task] += 1
        if not by_task[task]:
            del by_task[task]
    return chosen


def auto_annotate(directory: str | Path, store: AnnotationStore, fraction: float = CALVIN_FRACTION, seed: int = 0,
                  window_range: tuple[int, int] = WINDOW_RANGE, oversample: int = OVERSAMPLE,
                  on_progress: Progress = no_progress) -> AutoReport:
    """Top each recording up to about fraction x frames oracle-checked windows, the rarest tasks first (a file
    that cannot be read is skipped, with why, and the others are annotated); on_progress(share of frames done,
    what) as it goes."""
    if not 0 < fraction <= 1:
        raise AnnotationError(f"the share of frames to annotate must be in (0, 1] (CALVIN's is 0.01), got {fraction}")
    lo, hi = window_range
    if not 2 <= lo <= hi:
        raise AnnotationError(f"a window range must run from at least 2 frames to no less than that, not {window_range}")
    from hulc2_app.sim.env import PlayTableEnv
    from hulc2_app.tasks.catalog import get_task

    rng = np.random.default_rng(seed)
    summaries, skipped = scan(directory, store)
    report = AutoReport(recordings=len(summaries), frames=sum(s.frames for s in summaries), skipped=skipped)
    counts = collections.Counter(w.task for w in store.windows() if w.task)
    env = None
    total, done = max(report.frames, 1), 0  # frames of the recordings before this one
    for number, summary in enumerate(summaries, 1):
        existing = store.windows(summary.recording_id)
        wanted = max(1, int(round(fraction * summary.frames))) - len(existing)
        where = f"recording {number} of {len(summaries)}"
        base, done = done, done + summary.frames
        if summary.frames <= lo or wanted <= 0:
            continue
        env = env or PlayTableEnv(SimConfig(render=False))
        # reading the states is about half the work on a recording, judging the windows the other half
        try:
            snapshots = _snapshots(summary.path, env, lambda k, base=base, where=where: on_progress(
                (base + k / 2) / total, f"{where}: reading its states"))
        except UNREADABLE as exc:  # damage or bad metadata inside the file: the rest of the batch goes on
            report.skipped.append(f"{summary.path}: {unreadable_reason(exc)}")
            continue
        on_progress((base + summary.frames / 2) / total, f"{where}: judging windows")
        taken = {(w.start_frame, w.end_frame) for w in existing}
        candidates = [c for c in _candidates(snapshots, summary.jumps, wanted * oversample, window_range, rng)
                      if c[:2] not in taken]
        report.candidates += len(candidates)
        for start, end, name in _rarest_first(candidates, wanted, counts, rng):
            task = get_task(name)
            text = task.train[int(rng.integers(len(task.train)))]
            store.add(summary.recording_id, start, end, text, task=task.name, source="auto")
            report.added += 1
            report.per_task[task.name] = report.per_task.get(task.name, 0) + 1
    on_progress(1.0, f"{plural(report.added, 'window')} added")
    return report
