"""TeleopController: the live robot as the Teleop tab drives it — the sim loop, the teleop goal and
gripper, resets, and teleop recordings with the status line.

Everything that touches the simulation is posted to the sim thread (`SimLoop`); viser runs the
callbacks that call these methods concurrently in a thread pool.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from pathlib import Path

import numpy as np

from hulc2_app.record.recorder import RecordingError
from hulc2_app.record.session import EnvRecording
from hulc2_app.sim.env import PlayTableEnv, StepInfo
from hulc2_app.sim.observation import Observation
from hulc2_app.sim.rotations import mat_to_quat, quat_to_mat, rotvec_to_mat, top_down, yaw_of
from hulc2_app.ui.errors import UserError
from hulc2_app.ui.sim_loop import SimLoop

SLOW_RATE_HZ = 14.0  # below this while recording, the status line warns
SLOW_WARMUP_STEPS = 45  # the rate is measured over ~3 s of steps
# A keyboard nudge of the teleop goal per key press: (metres, degrees of yaw), by speed.
NUDGE_STEPS = {"fine": (0.005, 2.0), "normal": (0.02, 5.0), "fast": (0.05, 15.0)}


class TeleopController:
    """Owns the sim loop (the one thread that touches MjData) and the running teleop recording."""

    def __init__(self, env: PlayTableEnv, recordings_dir: Path,
                 on_saved: Callable[[Path], None] = lambda path: None) -> None:
        self.env = env
        self.recordings_dir = recordings_dir
        self.loop = SimLoop(env)
        self.lock_top_down = True
        self.recording_failure: str | None = None  # why the last recording stopped by itself, if it did
        self._on_saved = on_saved  # the finished file, to register it for annotation
        self._session: EnvRecording | None = None
        self._lock = threading.Lock()
        self.loop.add_listener(self._record_step)

    def start(self) -> None:
        self.loop.start()

    def close(self) -> None:
        if self._session is not None:
            self.stop_recording()
        self.loop.stop()

    # ---------------------------------------------------------------- the robot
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

    def nudge(self, offset, yaw_degrees: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """Move the teleop goal by offset (metres, world axes) and turn it about the vertical by yaw_degrees;
        returns the new goal (position, wxyz), kept in the workspace. An acting agent stops and the nudge
        starts from where the arm is, as a gizmo move does."""
        offset = np.asarray(offset, dtype=float)

        def apply(env: PlayTableEnv) -> None:
            if self.loop.source_name != "teleop":
                self.loop.sync_goal_to_target()
            turn = rotvec_to_mat(np.array([0.0, 0.0, np.radians(yaw_degrees)]))
            self.set_target(self.loop.goal_pos + offset, mat_to_quat(turn @ self.loop.goal_rot))

        self.loop.call(apply)
        return self.loop.call(lambda env: self.goal_pose())  # after set_target's own command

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

        self.loop.call(lambda env: self.reset_here(env, seed=int(seed)))

    def reset_here(self, env: PlayTableEnv, **reset) -> None:
        """In the sim thread: env.reset(**reset), an acting agent stopped, the teleop goal and an open gripper
        where the arm now is."""
        self.loop.obs = env.reset(**reset)
        self.loop.sync_goal_to_target()
        self.loop.gripper = 1.0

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
        self._on_saved(path)
        return path

    def _record_step(self, env: PlayTableEnv, obs: Observation, info: StepInfo) -> None:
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
