"""The simulation thread: the only thread that touches MjModel/MjData.

Other threads (viser runs its callbacks concurrently in a pool) post commands; the loop runs them
between steps, then steps the environment at 15 Hz real time towards the teleop goal.
"""

from __future__ import annotations

import collections
import queue
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from typing import Any

import numpy as np

from hulc2_app.sim.env import PlayTableEnv, StepInfo
from hulc2_app.sim.rotations import mat_to_rotvec, quat_to_mat

Listener = Callable[[PlayTableEnv, dict, StepInfo], None]


class SimLoop:
    """Steps an environment in real time; teleop sets a goal pose the TCP target moves towards."""

    def __init__(self, env: PlayTableEnv) -> None:
        self.env = env
        self._commands: queue.Queue[tuple[Callable[[PlayTableEnv], Any], Future]] = queue.Queue()
        self._listeners: list[Listener] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="sim", daemon=True)
        self.goal_pos, goal_rot = env.target_pose()
        self.goal_rot = goal_rot
        self.gripper = 1.0
        self.obs = env.observe()
        self.step_ms = 0.0
        self.steps = 0
        self._ticks: collections.deque[float] = collections.deque(maxlen=46)  # ~3 s of steps

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=5)

    def add_listener(self, listener: Listener) -> None:
        """Called in the sim thread after every step with (env, observation, info)."""
        self._listeners.append(listener)

    def post(self, command: Callable[[PlayTableEnv], Any]) -> Future:
        """Run command(env) in the sim thread before the next step; the future holds its result."""
        future: Future = Future()
        if not self._thread.is_alive() and not self._stop.is_set():
            future.set_result(command(self.env))  # not started (tests, start-up): run here
            return future
        self._commands.put((command, future))
        return future

    @property
    def rate_hz(self) -> float:
        """Steps per second over the last few seconds."""
        ticks = list(self._ticks)
        if len(ticks) < 2:
            return 0.0
        return (len(ticks) - 1) / max(ticks[-1] - ticks[0], 1e-9)

    def call(self, command: Callable[[PlayTableEnv], Any], timeout: float = 10.0) -> Any:
        return self.post(command).result(timeout)

    def set_goal(self, pos: np.ndarray, wxyz: np.ndarray) -> None:
        def apply(env: PlayTableEnv) -> None:
            low, high = env.config.workspace
            self.goal_pos = np.clip(np.asarray(pos, float), low, high)
            self.goal_rot = quat_to_mat(np.asarray(wxyz, float) / np.linalg.norm(wxyz))

        self.post(apply)

    def sync_goal_to_target(self) -> None:
        """After a reset the goal is wherever the controller's target now is (called in the sim thread)."""
        self.goal_pos, self.goal_rot = self.env.target_pose()

    def teleop_action(self) -> np.ndarray:
        """The rel action that moves the target towards the goal at the largest allowed step."""
        cfg = self.env.config
        pos, rot = self.env.target_pose()
        action = np.zeros(7)
        action[:3] = np.clip((self.goal_pos - pos) / cfg.rel_position_scale, -1.0, 1.0)
        action[3:6] = np.clip(mat_to_rotvec(self.goal_rot @ rot.T) / cfg.rel_rotation_scale, -1.0, 1.0)
        action[6] = self.gripper
        return action

    def _drain(self) -> None:
        while True:
            try:
                command, future = self._commands.get_nowait()
            except queue.Empty:
                return
            try:
                future.set_result(command(self.env))
            except Exception as exc:  # noqa: BLE001 - handed to whoever posted the command
                future.set_exception(exc)

    def _run(self) -> None:
        period = self.env.dt
        next_tick = time.perf_counter()
        while not self._stop.is_set():
            self._drain()
            started = time.perf_counter()
            self.obs, info = self.env.step(self.teleop_action())
            self.step_ms = (time.perf_counter() - started) * 1e3
            for listener in self._listeners:
                listener(self.env, self.obs, info)
            self.steps += 1
            self._ticks.append(time.perf_counter())
            next_tick += period
            delay = next_tick - time.perf_counter()
            if delay > 0:
                self._stop.wait(delay)
            elif delay < -period:  # fell behind (a slow command): don't try to catch up in a burst
                next_tick = time.perf_counter()
        self._drain()
