"""AppController: every action of the UI as a server-side method (what the tests call).

The viser callbacks only call these methods; anything that touches the simulation is posted to the
sim thread. Errors are exceptions with messages meant for the user (the UI shows them).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hulc2_app.affordance.predict import Prediction
from hulc2_app.affordance.runs import Run
from hulc2_app.annotate.store import AnnotationError, AnnotationStore, Window
from hulc2_app.config import SimConfig
from hulc2_app.record import schemas
from hulc2_app.record.reader import Recording, RecordingSummary, inspect
from hulc2_app.record.recorder import RecordingError
from hulc2_app.record.recovery import RecoveryResult, recover_all
from hulc2_app.record.session import EnvRecording
from hulc2_app.sim.env import PlayTableEnv
from hulc2_app.sim.rotations import mat_to_quat, quat_to_mat, top_down, yaw_of
from hulc2_app.ui.errors import UserError
from hulc2_app.ui.models import ModelsController
from hulc2_app.ui.sim_loop import SimLoop

__all__ = ["AffordanceView", "AppController", "FrameLabel", "RecordingRow", "UserError"]

SLOW_RATE_HZ = 14.0  # below this while recording, the status line warns
SLOW_WARMUP_STEPS = 45  # the rate is measured over ~3 s of steps


def _file_key(path: Path) -> tuple:
    try:
        stat = path.stat()
    except OSError:
        return ()
    return stat.st_size, stat.st_mtime_ns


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


@dataclass(frozen=True)
class AffordanceView:
    """One prediction for the Affordance tab, with the frame it was made on and that frame's label."""

    prediction: Prediction
    rgb: np.ndarray
    run: Run
    text: str
    frame: int | None  # None: the live camera
    label: FrameLabel | None

    @property
    def label_error_px(self) -> float | None:
        if self.label is None:
            return None
        return float(np.linalg.norm(self.prediction.pixel - self.label.static_uv))


class AppController:
    """Owns the environment (through the sim loop), the recorder and the annotation store; `models`
    holds the training job and the affordance model in use."""

    def __init__(self, recordings: str | Path = "recordings", config: SimConfig = SimConfig(),
                 models: str | Path = "models") -> None:
        self.recordings_dir = Path(recordings)
        self.recordings_dir.mkdir(parents=True, exist_ok=True)
        self.recovered: list[RecoveryResult] = recover_all(self.recordings_dir)
        self.env = PlayTableEnv(config)
        self.loop = SimLoop(self.env)
        self.store = AnnotationStore(self.recordings_dir / "annotations.sqlite3")
        self._session: EnvRecording | None = None
        self._lock = threading.Lock()
        self.lock_top_down = True
        self.loop.add_listener(self._record_step)
        self._open: Recording | None = None
        self._open_frames: list[dict] | None = None
        self._open_labels: dict[int, FrameLabel] | None = None
        self.models = ModelsController(models, self.recordings_dir, self.store)
        self._live_calibration = None
        self._verified: dict[str, tuple[tuple, RecordingSummary]] = {}  # path -> (size, mtime), full check
        self.recording_failure: str | None = None  # why the last recording stopped by itself, if it did

    def start(self) -> None:
        self.loop.start()

    def close(self) -> None:
        self.models.close()
        if self._session is not None:
            self.stop_recording()
        self.loop.stop()
        if self._open is not None:
            self._open.close()
        self.env.close()

    # ---------------------------------------------------------------- teleop
    def set_target(self, position, wxyz) -> None:
        """Move the TCP goal (the gizmo); with the top-down lock only its yaw is kept."""
        wxyz = np.asarray(wxyz, dtype=float)
        if not (np.all(np.isfinite(position)) and np.all(np.isfinite(wxyz))) or np.linalg.norm(wxyz) < 1e-9:
            raise UserError("the target pose is not a valid position and rotation")
        if self.lock_top_down:
            wxyz = mat_to_quat(top_down(yaw_of(quat_to_mat(wxyz / np.linalg.norm(wxyz)))))
        self.loop.set_goal(np.asarray(position, dtype=float), wxyz)

    def goal_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """The teleop goal (position, wxyz): where the gizmo should be shown."""
        return self.loop.goal_pos.copy(), mat_to_quat(self.loop.goal_rot)

    def set_gripper(self, open_: bool) -> None:
        self.loop.gripper = 1.0 if open_ else -1.0

    def toggle_gripper(self) -> bool:
        """Open a closed gripper or close an open one; returns True if it is now open."""
        self.set_gripper(self.loop.gripper < 0)
        return self.loop.gripper > 0

    def reset(self, seed: int) -> None:
        """A new seeded scene (refused while recording: a recording is one reset-free stream)."""
        if self._session is not None:
            raise UserError("stop the recording before resetting: a recording is one reset-free stream")

        def apply(env: PlayTableEnv) -> None:
            self.loop.obs = env.reset(seed=int(seed))
            self.loop.sync_goal_to_target()
            self.loop.gripper = 1.0

        self.loop.call(apply)

    def tcp_pose(self) -> tuple[np.ndarray, np.ndarray]:
        return self.loop.call(lambda env: env.tcp_pose())

    # ---------------------------------------------------------------- recording
    @property
    def recording(self) -> bool:
        return self._session is not None

    def start_recording(self) -> str:
        """Start a teleop recording; one at a time."""
        with self._lock:
            if self._session is not None:
                raise UserError("a recording is already running; stop it first")

            def begin(env: PlayTableEnv) -> EnvRecording:
                session = EnvRecording(env, self.recordings_dir, source="teleop")
                session.start(self.loop.obs)
                return session

            self._session = self.loop.call(begin)
            self.recording_failure = None
            return self._session.recorder.name

    def stop_recording(self) -> Path:
        """Finish the running recording: finalised, renamed and registered for annotation.

        Whatever happens, no recording is running afterwards; if the file cannot be finalised the
        error says where its frames are (every second up to now is on disk and recoverable).
        """
        with self._lock:
            if self._session is None:
                raise UserError("no recording is running")
            session = self._session

            def finish(env: PlayTableEnv) -> Path:
                self._session = None
                return session.close()

            try:
                path = self.loop.call(finish)
            except (OSError, RecordingError) as exc:
                raise UserError(f"the recording could not be finalised ({exc}); its frames up to the last second "
                                f"are in {session.recorder.path.name}, which is recovered at the next start "
                                "(or with `hulc2-app recover`)") from None
        summary = inspect(path)
        self.store.register_recording(summary.recording_id, path, summary.frames, summary.control_hz)
        return path

    def _record_step(self, env: PlayTableEnv, obs: dict, info) -> None:
        session = self._session
        if session is None:
            return
        try:
            session.step(None, obs, info)
        except (OSError, RecordingError) as exc:  # disk full, file removed: stop, keep what is on disk
            self._session = None
            self.recording_failure = (f"recording {session.recorder.name} stopped: {exc}; every second up to now "
                                      f"is in {session.recorder.path.name} (recovered at the next start)")

    def recording_status(self) -> dict:
        session = self._session
        if session is None:
            return {"recording": False, "failure": self.recording_failure}
        rec = session.recorder
        return {"recording": True, "name": rec.name, "frames": rec.frames, "seconds": rec.duration_s,
                "megabytes": rec.bytes_written / 1e6, "failure": None}

    def status(self) -> dict:
        """What the status line shows; `slow` is a warning when the sim cannot keep its rate while recording
        (the recording then holds fewer frames than seconds of wall time, and its metadata says so)."""
        hz, recording = self.loop.rate_hz, self.recording_status()
        slow = None
        if recording["recording"] and 0 < hz < SLOW_RATE_HZ and self.loop.steps > SLOW_WARMUP_STEPS:
            slow = (f"the simulation runs at {hz:.1f} Hz, below its {self.env.config.control_hz:.0f} Hz: "
                    "this machine is busy (close other browser tabs or jobs)")
        return {"sim_hz": hz, "step_ms": self.loop.step_ms, "render_ms": self.env.render_ms, "slow": slow, **recording}

    # ---------------------------------------------------------------- recordings and annotation
    def recordings(self) -> list[RecordingRow]:
        """Every recording in the folder, newest first, with its annotation count."""
        counts: dict[str, int] = {}
        for w in self.store.windows():
            counts[w.recording_id] = counts.get(w.recording_id, 0) + 1
        rows = []
        paths = sorted(self.recordings_dir.glob(f"*{schemas.FINAL_SUFFIX}"), reverse=True)
        for path in paths:
            summary = self._checked(path) or inspect(path)
            n = counts.get(summary.recording_id or "", 0)
            rows.append(RecordingRow(summary, n, n / summary.frames if summary.frames else 0.0))
        return rows

    def _checked(self, path: Path) -> RecordingSummary | None:
        """The full check (every chunk's CRC) of a file made when it was opened, if it is unchanged since."""
        entry = self._verified.get(str(path))
        return entry[1] if entry is not None and entry[0] == _file_key(path) else None

    def open_recording(self, path: str | Path) -> Recording:
        """Open a recording for browsing, checking every chunk first (a flipped bit inside is not in the
        summary the list reads); damaged or vanished files raise UserError and are marked in the list."""
        path = Path(path)
        if not path.exists():
            raise UserError(f"{path.name} is gone (deleted or moved); refresh the list")
        summary = self._checked(path)
        if summary is None:
            summary = inspect(path, verify=True)
            self._verified[str(path)] = (_file_key(path), summary)
        if summary.damaged:
            raise UserError(f"{path.name} is damaged ({summary.problem}); run `hulc2-app recover {path}` "
                            "to keep every readable second of it")
        try:
            recording = Recording(path)
        except (RecordingError, OSError) as exc:
            raise UserError(str(exc)) from None
        if self._open is not None:
            self._open.close()
        self._open, self._open_frames, self._open_labels = recording, None, None
        self.store.register_recording(recording.recording_id, path, len(recording), recording.control_hz)
        return recording

    @property
    def recording_open(self) -> bool:
        return self._open is not None

    @property
    def opened(self) -> Recording:
        if self._open is None:
            raise UserError("open a recording first")
        if not self._open.path.exists():
            raise UserError(f"{self._open.path.name} was deleted while open; pick another recording")
        return self._open

    def frame(self, index: int) -> dict:
        try:
            return self.opened.frame(int(index))
        except IndexError as exc:
            raise UserError(str(exc)) from None
        except (RecordingError, OSError) as exc:
            raise UserError(f"cannot read frame {index}: {exc}") from None

    def suggest(self, start: int, end: int) -> tuple[str | None, str]:
        """The oracle's task for a window (judged from the recorded states) and a paraphrase for it."""
        from hulc2_app.tasks.catalog import get_task
        from hulc2_app.tasks.oracle import detect
        from hulc2_app.tasks.symbolic import snapshot

        recording = self.opened
        if not 0 <= start < end < len(recording):
            raise UserError(f"window {start}..{end} is outside the recording (0..{len(recording) - 1})")
        first, last = recording.frame(start, images=False)["state"], recording.frame(end, images=False)["state"]
        probe = self._probe_env()
        probe.set_state(first)
        before = snapshot(probe)
        probe.set_state(last)
        done = detect(before, snapshot(probe))
        if not done:
            return None, ""
        task = get_task(done[0])
        return task.name, task.train[0]

    def _probe_env(self) -> PlayTableEnv:
        """A physics-only environment for judging recorded states (never the live one)."""
        if not hasattr(self, "_probe"):
            self._probe = PlayTableEnv(SimConfig(render=False))
        return self._probe

    def save_annotation(self, start: int, end: int, text: str, task: str | None = None) -> Window:
        self._open_labels = None  # labels live inside annotated windows
        try:
            return self.store.add(self.opened.recording_id, int(start), int(end), text, task=task or None)
        except AnnotationError as exc:
            raise UserError(str(exc)) from None

    def update_annotation(self, window_id: int, start: int, end: int, text: str) -> Window:
        self._open_labels = None
        try:
            return self.store.update(int(window_id), start_frame=int(start), end_frame=int(end), text=text)
        except AnnotationError as exc:
            raise UserError(str(exc)) from None

    def delete_annotation(self, window_id: int) -> None:
        self._open_labels = None
        try:
            self.store.delete(int(window_id))
        except AnnotationError as exc:
            raise UserError(str(exc)) from None

    def frame_labels(self) -> dict[int, FrameLabel]:
        """Affordance labels of the open recording's annotated frames, by frame."""
        from hulc2_app.annotate.labels import extract_recording

        if self._open_labels is not None:
            return self._open_labels
        if self._open_frames is None:  # read once per opened recording: long ones take seconds
            self._open_frames = list(self.opened.iter_frames(images=False))
        labels = extract_recording(self.opened, self.store, self._probe_env(), frames=self._open_frames)
        self._open_labels = {
            f: FrameLabel(labels.static_uv[i], labels.gripper_uv[i], float(labels.static_depth[i]), labels.world[i])
            for i, f in enumerate(labels.frame)}
        return self._open_labels

    def annotations(self) -> list[Window]:
        return self.store.windows(self.opened.recording_id)

    def coverage(self) -> dict:
        return self.store.coverage(self.opened.recording_id)

    # ---------------------------------------------------------------- affordances
    def predict_affordance(self, text: str, frame: int | None = None) -> AffordanceView:
        """The active model on the live static camera (frame None) or a frame of the open recording."""
        from hulc2_app.annotate.labels import static_calibration

        if frame is None:
            rgb = self.loop.obs["rgb_static"]
            if self._live_calibration is None:  # the static camera never moves
                self._live_calibration = self.loop.call(lambda env: env.camera_calibrations()["static"])
            calibration, label = self._live_calibration, None
        else:
            rgb = self.frame(frame)["rgb_static"]
            calibration = static_calibration(self.opened)
            label = self.frame_labels().get(int(frame))
        prediction, run = self.models.predict(rgb, text, calibration)
        return AffordanceView(prediction, rgb, run, " ".join(text.split()), frame, label)
