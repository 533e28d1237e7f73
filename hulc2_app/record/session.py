"""Recording an environment as it runs: the glue between PlayTableEnv steps and the Recorder.

Frame k holds the observation at step k and the action taken from it (CALVIN's convention). A run that must
keep the state it ended in (an agent's: where the oracle saw its task done) ends with finish(), which writes the
last observation too, its action holding still.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hulc2_app.record.recorder import RecordConfig, Recorder
from hulc2_app.sim.env import PlayTableEnv, StepInfo
from hulc2_app.sim.observation import Observation
from hulc2_app.sim.rotations import mat_to_euler


class EnvRecording:
    """Feeds an environment's steps to a Recorder; call start(obs) after reset, then step()."""

    def __init__(self, env: PlayTableEnv, directory: str | Path, source: str, seed: int | None = None,
                 name: str | None = None, config: RecordConfig = RecordConfig()) -> None:
        self.env = env
        self.recorder = Recorder(directory, source=source, scene_hash=env.scene_hash, control_hz=env.config.control_hz,
                                 calibrations=env.camera_calibrations(), seed=seed, name=name, config=config)
        self._obs: Observation | None = None
        self._calibrations = None
        self._tcp = None
        self._hold: tuple[np.ndarray, np.ndarray] | None = None  # (rel, abs) that keeps the pending frame's pose

    def start(self, obs: Observation) -> None:
        """The observation the first recorded action will be taken from."""
        self._remember(obs)

    def _remember(self, obs: Observation) -> None:
        self._obs = obs
        self._calibrations = self.env.camera_calibrations()
        self._tcp = self.env.tcp_pose()
        pos, rot = self.env.target_pose()
        gripper = self.env.gripper_command
        self._hold = (np.r_[np.zeros(6), gripper], np.r_[pos, mat_to_euler(rot), gripper])

    def step(self, action: np.ndarray, obs: Observation, info: StepInfo) -> None:
        """Record the frame the action was taken from; obs (after the action) becomes the next one."""
        if self._obs is None:
            raise RuntimeError("call start(observation) before recording steps")
        self.recorder.write(self._obs, info.rel, info.abs, self._calibrations, self._tcp)
        self._remember(obs)

    def finish(self) -> None:
        """Write the observation after the last action as a final frame, holding still (nothing if none is
        pending): the state the run ended in, which annotating the run judges its task by."""
        if self._obs is None or self._hold is None:
            return
        self.recorder.write(self._obs, *self._hold, self._calibrations, self._tcp)
        self._obs = None

    def close(self) -> Path:
        return self.recorder.close()
