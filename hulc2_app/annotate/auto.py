"""Auto-annotation: sample windows across recordings, keep those in which the oracle sees a task done.

The oracle judges each window from the recorded MuJoCo states at its first and last frame (restored
in a physics-only environment), so teleop recordings are labelled the same way as scripted ones.
Kept windows get one of the task's training paraphrases; the held-out paraphrases stay unseen.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hulc2_app.annotate.store import AnnotationError, AnnotationStore
from hulc2_app.config import DATA, SimConfig
from hulc2_app.record.reader import Recording, RecordingSummary, inspect
from hulc2_app.record.recorder import RecordingError
from hulc2_app.record.schemas import FINAL_SUFFIX

CALVIN_FRACTION = DATA.annotate_fraction
WINDOW_RANGE = (32, 64)


@dataclass
class AutoReport:
    recordings: int = 0
    frames: int = 0
    candidates: int = 0
    added: int = 0
    per_task: dict[str, int] = field(default_factory=dict)
    skipped: list[str] = field(default_factory=list)  # "path: why" for each file that could not be read

    def to_dict(self) -> dict:
        return dict(self.__dict__)


def scan(directory: str | Path, store: AnnotationStore) -> tuple[list[RecordingSummary], list[str]]:
    """Register every valid recording in the folder with the store; (valid summaries, skipped paths)."""
    valid, skipped = [], []
    for path in sorted(Path(directory).glob(f"*{FINAL_SUFFIX}")):
        summary = inspect(path)
        if summary.damaged or not summary.recording_id or summary.control_hz is None:
            skipped.append(f"{path}: {summary.problem or 'not a recording of this app (no id or control rate)'}")
            continue
        store.register_recording(summary.recording_id, path, summary.frames, summary.control_hz)
        valid.append(summary)
    return valid, skipped


def _states(path: str) -> np.ndarray:
    with Recording(path) as recording:
        return np.stack([f["state"] for f in recording.iter_frames(images=False)])


def auto_annotate(directory: str | Path, store: AnnotationStore, fraction: float = CALVIN_FRACTION, seed: int = 0,
                  window_range: tuple[int, int] = WINDOW_RANGE, max_tries_per_window: int = 30) -> AutoReport:
    """Add about fraction x frames oracle-checked windows to the store, spread over the recordings."""
    if not 0 < fraction <= 1:
        raise AnnotationError(f"the share of frames to annotate must be in (0, 1] (CALVIN's is 0.01), got {fraction}")
    from hulc2_app.sim.env import PlayTableEnv
    from hulc2_app.tasks.catalog import get_task
    from hulc2_app.tasks.oracle import detect
    from hulc2_app.tasks.symbolic import snapshot

    rng = np.random.default_rng(seed)
    summaries, skipped = scan(directory, store)
    report = AutoReport(recordings=len(summaries), frames=sum(s.frames for s in summaries), skipped=skipped)
    env = None
    lo, hi = window_range
    for summary in summaries:
        if summary.frames <= hi:
            continue
        env = env or PlayTableEnv(SimConfig(render=False))
        try:
            states = _states(summary.path)
        except (RecordingError, OSError) as exc:  # damage inside the file: the rest of the batch goes on
            report.skipped.append(f"{summary.path}: {exc}")
            continue
        wanted = max(1, int(round(fraction * summary.frames)))
        existing = {(w.start_frame, w.end_frame) for w in store.windows(summary.recording_id)}
        added = 0
        for _ in range(wanted * max_tries_per_window):
            if added >= wanted:
                break
            length = int(rng.integers(lo, hi + 1))
            start = int(rng.integers(0, summary.frames - length))
            end = start + length - 1
            if (start, end) in existing or any(start <= j < end for j in summary.jumps):
                continue
            report.candidates += 1
            env.set_state(states[start])
            first = snapshot(env)
            env.set_state(states[end])
            done = detect(first, snapshot(env))
            if not done:
                continue
            task = get_task(done[int(rng.integers(len(done)))])
            text = task.train[int(rng.integers(len(task.train)))]
            store.add(summary.recording_id, start, end, text, task=task.name, source="auto")
            existing.add((start, end))
            added += 1
            report.per_task[task.name] = report.per_task.get(task.name, 0) + 1
        report.added += added
    return report
