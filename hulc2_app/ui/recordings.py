"""RecordingsController: the recordings folder as the Recordings tab browses and annotates it.

viser runs callbacks concurrently (the window slider alone triggers a suggestion on every move), and
they share one open Recording (one file handle, one seeking reader) and one physics-only env that
judges recorded states: one lock serialises everything that touches either.

Before an annotation is saved, check_annotation says where it contradicts what is known: the oracle saw no task in
the window, or another task than the instruction reads as (ui/judge.py), or the window mostly overlaps one that
already has another instruction.
"""

from __future__ import annotations

import dataclasses
import threading
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hulc2_app.annotate.rows import Window
from hulc2_app.annotate.store import AnnotationStore
from hulc2_app.config import SimConfig
from hulc2_app.files import file_key
from hulc2_app.language import clean_instruction
from hulc2_app.record import schemas
from hulc2_app.record.reader import Recording
from hulc2_app.record.recorder import RecordingError
from hulc2_app.record.summary import RecordingSummary, inspect
from hulc2_app.sim.env import PlayTableEnv
from hulc2_app.sim.observation import Frame
from hulc2_app.ui.errors import UserError
from hulc2_app.ui.judge import Judgement, TaskJudge
from hulc2_app.ui.replay import scene_version_problem

MOSTLY = 0.5  # a window overlapping more than this share of the shorter one is about the same stretch
FRAME_PARTS = ("state", "scene_obs")  # what every frame the tab shows must have (and its images, when asked for)
NOT_OURS = "it was not written by this app or was changed since; Foxglove can show what it holds"


@dataclass
class RecordingRow:
    """One line of the Recordings tab."""

    summary: RecordingSummary
    windows: int
    coverage: float  # windows per frame (CALVIN's target is 0.01)

    @property
    def label(self) -> str:
        s = self.summary
        mark = " [damaged]" if s.damaged else (" [recovered]" if s.recovered else "")
        return f"{Path(s.path).stem}  {s.duration_s:.0f} s  {s.frames} fr  {self.windows} ann{mark}"


@dataclass(frozen=True)
class FrameLabel:
    """A recorded frame's affordance label: where the gripper will close, as the cameras see it."""

    static_uv: np.ndarray
    gripper_uv: np.ndarray  # NaN when out of the gripper camera's view
    depth: float  # metres along the static camera's axis
    world: np.ndarray


def overlap_share(a: tuple[int, int], b: tuple[int, int]) -> float:
    """How much two inclusive frame windows overlap, as a share of the shorter one."""
    shared = min(a[1], b[1]) - max(a[0], b[0]) + 1
    return max(shared, 0) / min(a[1] - a[0] + 1, b[1] - b[0] + 1)


def _complete(recording: Recording, index: int, images: bool) -> Frame:
    """A frame with every part the tab shows; RecordingError naming what is missing (a file from elsewhere can
    hold frames without them)."""
    frame = recording.frame(index, images)
    missing = [part for part in (*FRAME_PARTS, *(("rgb_static", "rgb_gripper") if images else ())) if part not in frame]
    if missing:
        raise RecordingError(f"frame {index} of {recording.path.name} has no {' or '.join(missing)}: {NOT_OURS}")
    return frame


def contradictions(window: tuple[int, int], text: str, seen: list[str] | None, judged: Judgement | None,
                   others: list[Window]) -> list[str]:
    """What speaks against annotating `window` with `text`, each with what to do about it: the oracle's tasks done in
    the window (None: not judged), the instruction's judged catalog task, the recording's other windows."""
    start, end = window
    problems = []
    if seen is not None and not seen:
        problems.append(f"The oracle sees no task done in frames {start}-{end}: move the window to where a task "
                        "finishes (the timeline's task ends), or save anyway if the text describes motion only.")
    elif seen and judged is not None and judged.task not in seen:
        problems.append(f"The oracle sees {' and '.join(seen)} done in frames {start}-{end}, but the instruction reads "
                        f"as {judged.describe()}: reword it, or move the window.")
    key = clean_instruction(text).lower()
    for other in others:
        if other.text.lower() != key and overlap_share(window, (other.start_frame, other.end_frame)) > MOSTLY:
            problems.append(f"Window #{other.id} ({other.start_frame}-{other.end_frame}) covers mostly the same "
                            f"frames with another instruction, “{other.text}”: update that one instead, or save "
                            "anyway to keep both.")
    return problems


class RecordingsController:
    """The list of recordings, the one open for browsing, its frames, labels and annotations."""

    def __init__(self, recordings_dir: Path, store: AnnotationStore, judge: TaskJudge | None = None) -> None:
        self.recordings_dir = recordings_dir
        self.store = store
        self.judge = judge or TaskJudge()  # its sentence encoder loads on the first free-text check
        self._probe = PlayTableEnv(SimConfig(render=False))  # judges recorded states, never the live env
        self.scene_problem: str | None = None  # why the open recording's states do not fit this scene
        self._lock = threading.RLock()
        self._open: Recording | None = None
        self.events: list[dict] = []  # the open recording's events
        self._open_frames: list[Frame] | None = None
        self._open_labels: dict[int, FrameLabel] | None = None
        self._labels_revision: tuple = ()  # the store's revision the labels were extracted at
        # path -> ((size, mtime), the full check, why it cannot be opened though its chunks are intact or None)
        self._verified: dict[str, tuple[tuple, RecordingSummary, str | None]] = {}

    def close(self) -> None:
        with self._lock:
            if self._open is not None:
                self._open.close()
                self._open = None
            self._probe.close()

    def register(self, path: Path) -> None:
        """Make a finished recording known to the annotation store."""
        summary = inspect(path)
        self.store.register_recording(summary.recording_id, path, summary.frames, summary.control_hz)

    # ---------------------------------------------------------------- the list
    def recordings(self) -> list[RecordingRow]:
        """Every recording in the folder, newest first, with its annotation count."""
        counts: dict[str, int] = {}
        for w in self.store.windows():
            counts[w.recording_id] = counts.get(w.recording_id, 0) + 1
        rows = []
        for path in sorted(self.recordings_dir.glob(f"*{schemas.FINAL_SUFFIX}"), reverse=True):
            summary = self._checked(path) or inspect(path)
            n = counts.get(summary.recording_id or "", 0)
            rows.append(RecordingRow(summary, n, n / summary.frames if summary.frames else 0.0))
        return rows

    def _checked(self, path: Path) -> RecordingSummary | None:
        """The full check (every chunk's CRC) of a file made when it was opened, if it is unchanged since; a file
        that could not be opened is marked damaged with why."""
        entry = self._verified.get(str(path))
        return entry[1] if entry is not None and entry[0] == file_key(path) else None

    def _refuse(self, path: Path, summary: RecordingSummary, exc: Exception) -> UserError:
        """A file whose chunks are intact but whose content is not what this app writes (its metadata, events or
        frames do not parse): marked damaged in the list, with a message that names it, says why and what to do
        (a RecordingError's own message does)."""
        message = str(exc) if isinstance(exc, RecordingError) else (
            f"cannot open {path.name} ({type(exc).__name__}: {exc}): {NOT_OURS}")
        self._verified[str(path)] = (file_key(path), dataclasses.replace(summary, damaged=True, problem=message), message)
        return UserError(message)

    # ---------------------------------------------------------------- the open recording
    def open_recording(self, path: str | Path) -> Recording:
        """Open a recording for browsing, checking every chunk first (a flipped bit inside is not in the
        summary the list reads); damaged or vanished files raise UserError and are marked in the list."""
        path = Path(path)
        if not path.exists():
            raise UserError(f"{path.name} is gone (deleted or moved); refresh the list")
        entry = self._verified.get(str(path))
        if entry is None or entry[0] != file_key(path):
            entry = self._verified[str(path)] = (file_key(path), inspect(path, verify=True), None)
        _, summary, refused = entry
        if refused is not None:
            raise UserError(refused)
        if summary.damaged:
            raise UserError(f"{path.name} is damaged ({summary.problem}); run `hulc2-app recover {path}` "
                            "to keep every readable second of it")
        try:
            recording = Recording(path)
        except OSError as exc:
            raise UserError(f"cannot read {path.name} ({exc.strerror or exc})") from None
        except (RecordingError, ValueError) as exc:  # ValueError: metadata that does not parse (a number, JSON)
            raise self._refuse(path, summary, exc) from None
        try:  # read before it replaces the open one: a file that fails here leaves that one open
            events = recording.events()
            first = _complete(recording, 0, images=False) if len(recording) else None
        except (RecordingError, ValueError) as exc:  # ValueError: an event that is not JSON
            recording.close()
            raise self._refuse(path, summary, exc) from None
        except OSError as exc:  # the disk, not the file: nothing is marked
            recording.close()
            raise UserError(f"cannot read {path.name} ({exc.strerror or exc})") from None
        with self._lock:
            if self._open is not None:
                self._open.close()
            self._open, self._open_frames, self._open_labels = recording, None, None
            self.events = events
            self.scene_problem = None if first is None else scene_version_problem(first["state"].size,
                                                                                  self._probe.get_state().size)
        self.store.register_recording(recording.recording_id, path, len(recording), recording.control_hz)
        return recording

    @property
    def recording_open(self) -> bool:
        return self._open is not None

    @property
    def opened(self) -> Recording:
        recording = self._open
        if recording is None:
            raise UserError("open a recording first")
        if not recording.path.exists():
            raise UserError(f"{recording.path.name} was deleted while open; pick another recording")
        return recording

    def frame(self, index: int, images: bool = True) -> Frame:
        with self._lock:
            try:
                return _complete(self.opened, int(index), images)
            except IndexError as exc:
                raise UserError(str(exc)) from None
            except (RecordingError, OSError) as exc:
                raise UserError(f"cannot read frame {index}: {exc}") from None

    def window_tasks(self, start: int, end: int) -> list[str]:
        """The tasks the oracle sees done between a window's first and last frame (from the recorded states)."""
        from hulc2_app.tasks.oracle import detect
        from hulc2_app.tasks.symbolic import snapshot

        with self._lock:
            n = len(self.opened)
            if not 0 <= start < end < n:
                raise UserError(f"window {start}..{end} is outside the recording (0..{n - 1})")
            if self.scene_problem:
                raise UserError(self.scene_problem)
            self._probe.set_state(self.frame(start, images=False)["state"])
            before = snapshot(self._probe)
            self._probe.set_state(self.frame(end, images=False)["state"])
            return list(detect(before, snapshot(self._probe)))

    def suggest(self, start: int, end: int) -> tuple[str | None, str]:
        """The oracle's task for a window (judged from the recorded states) and a paraphrase for it."""
        from hulc2_app.tasks.catalog import get_task

        done = self.window_tasks(start, end)
        if not done:
            return None, ""
        task = get_task(done[0])
        return task.name, task.train[0]

    def check_annotation(self, start: int, end: int, text: str) -> list[str]:
        """What contradicts saving this annotation (empty: nothing known); text the store would refuse is left to
        save_annotation to explain. The judge runs only when the oracle saw a task, so the common case is fast."""
        try:
            text = clean_instruction(text)
        except ValueError:
            return []
        seen = None if self.scene_problem else self.window_tasks(int(start), int(end))
        try:
            judged = self.judge.judge(text) if seen else None
        except UserError:  # no sentence encoder here: the other checks still run, saving is not blocked
            judged = None
        return contradictions((int(start), int(end)), text, seen, judged, self.annotations())

    def frame_labels(self) -> dict[int, FrameLabel]:
        """Affordance labels of the open recording's annotated frames, by frame."""
        from hulc2_app.annotate.labels import extract_recording

        with self._lock:
            revision = self.store.revision()  # labels live inside annotated windows, which anyone may change
            if self._open_labels is not None and self._labels_revision == revision:
                return self._open_labels
            if self.scene_problem:
                return {}
            recording = self.opened
            if self._open_frames is None:  # read once per opened recording: long ones take seconds
                self._open_frames = list(recording.iter_frames(images=False))
            labels = extract_recording(recording, self.store, self._probe, frames=self._open_frames)
            self._open_labels = {
                f: FrameLabel(labels.static_uv[i], labels.gripper_uv[i], float(labels.static_depth[i]), labels.world[i])
                for i, f in enumerate(labels.frame)}
            self._labels_revision = revision
            return self._open_labels

    # ---------------------------------------------------------------- annotations
    def save_annotation(self, start: int, end: int, text: str, task: str | None = None) -> Window:
        return self.store.add(self.opened.recording_id, int(start), int(end), text, task=task or None)

    def update_annotation(self, window_id: int, start: int, end: int, text: str) -> Window:
        return self.store.update(int(window_id), start_frame=int(start), end_frame=int(end), text=text)

    def delete_annotation(self, window_id: int) -> None:
        self.store.delete(int(window_id))

    def annotation(self, window_id: int) -> Window:
        return self.store.get(int(window_id))

    def annotations(self) -> list[Window]:
        return self.store.windows(self.opened.recording_id)

    def coverage(self) -> dict:
        return self.store.coverage(self.opened.recording_id)
