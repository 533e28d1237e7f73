"""Recording review: the recorded scene restored in a viewer copy of the live model, and playback at the recording's
rate.

The sim thread owns the live MjData (ui/sim_loop.py), so a recorded state never goes there: it is restored into a
second MjData of the same model, which only the 3D view reads. mj_forward reads the model and writes only its own
data, so this runs beside the sim thread.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

import mujoco
import numpy as np

from hulc2_app.sim import layout
from hulc2_app.sim.env import STATE_SPEC
from hulc2_app.ui.errors import UserError

# scene_obs (sim/env.py): drawer, slider, the 3 buttons, then the 3 lights in layout.LIGHTS order.
SCENE_OBS_LIGHTS = slice(5, 8)


def scene_version_problem(state_size: int, expected: int) -> str | None:
    """Why a recording's states cannot be restored in this scene (None when they can)."""
    if state_size == expected:
        return None
    return (f"this recording's simulator states have {state_size} numbers and this scene's have {expected}: it was "
            "recorded with another scene version, so its frames are shown but not its 3D scene, oracle suggestions "
            "or labels (record it again with this version to use them)")


def recorded_lights(scene_obs: np.ndarray) -> dict[str, bool]:
    """The lamps as a recorded frame's scene_obs has them."""
    return {c: bool(v > 0.5) for c, v in zip(layout.LIGHTS, scene_obs[SCENE_OBS_LIGHTS], strict=True)}


class ViewerCopy:
    """A second MjData of the live model that recorded states are restored into, for the 3D view only."""

    def __init__(self, model: mujoco.MjModel) -> None:
        self.model = model
        self.data = mujoco.MjData(model)
        self.state_size = mujoco.mj_stateSize(model, STATE_SPEC)

    def restore(self, state: np.ndarray) -> mujoco.MjData:
        """The copy with a recorded mj_getState vector restored and forwarded (poses computed); a state of another
        size (another scene version) is a UserError. One caller at a time: the view reads what this writes."""
        state = np.asarray(state, np.float64)
        problem = scene_version_problem(state.size, self.state_size)
        if problem is not None:
            raise UserError(problem)
        mujoco.mj_setState(self.model, self.data, state, STATE_SPEC)
        mujoco.mj_forward(self.model, self.data)
        return self.data


class Playback:
    """Plays at a fixed rate in real time: a daemon thread calls step(n) with the n >= 1 frames due since its last
    call (more than one when a step or the machine was slow: frames are skipped, the pace kept) until step returns
    False (the end) or stop() is called; on_end runs once when it stops either way."""

    def __init__(self, step: Callable[[int], bool], hz: float, on_end: Callable[[], None] = lambda: None) -> None:
        self._step, self._period, self._on_end = step, 1.0 / hz, on_end
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="playback", daemon=True)

    def start(self) -> Playback:
        self._thread.start()
        return self

    @property
    def playing(self) -> bool:
        return self._thread.is_alive() and not self._stop.is_set()

    def stop(self) -> None:
        """Stop now (returns once the current step is done, unless called from the step itself)."""
        self._stop.set()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout=5)

    def _run(self) -> None:
        started, done = time.perf_counter(), 0
        try:
            while not self._stop.wait(max(started + (done + 1) * self._period - time.perf_counter(), 0.0)):
                due = int((time.perf_counter() - started) / self._period)
                if not self._step(max(due - done, 1)):
                    break
                done = max(due, done + 1)
        except Exception:  # noqa: BLE001 - a failed frame ends playback, not the app
            logging.getLogger(__name__).exception("playback stopped")
        finally:
            self._stop.set()
            self._on_end()
