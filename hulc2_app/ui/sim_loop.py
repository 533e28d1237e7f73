"""The simulation thread: the only thread that touches MjModel/MjData.

Other threads (viser runs its callbacks concurrently in a pool) post commands; the loop runs them
between steps, then steps the environment at 15 Hz real time with the action of its one active
source: teleop (the gizmo's goal) or an agent on a task, until the agent's rollout ends or the gizmo
is moved, when control goes back to teleop.
"""

from __future__ import annotations

import collections
import logging
import queue
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from typing import Any, Protocol

import numpy as np

from hulc2_app.sim.env import PlayTableEnv, StepInfo
from hulc2_app.sim.observation import Observation
from hulc2_app.sim.rotations import mat_to_rotvec, quat_to_mat
from hulc2_app.tasks.catalog import Task
from hulc2_app.tasks.episode import Agent, Episode, RolloutResult

Listener = Callable[[PlayTableEnv, dict, StepInfo], None]
Stepped = tuple[np.ndarray, Observation, StepInfo]


class ActionSource(Protocol):
    """What drives the arm in the sim thread: one env step per call, until it is done."""

    name: str

    def advance(self, obs: Observation) -> Stepped | None:
        """Step the env once with this source's action on obs; None when it has nothing more to do."""
        ...

    @property
    def done(self) -> bool:
        """Whether control should go back to teleop."""
        ...

    def finish(self) -> None:
        """End it now and report how it went (called once, as control goes back to teleop)."""
        ...


class Teleop:
    """The gizmo: moves the TCP target towards a goal pose at the largest allowed rel step."""

    name = "teleop"
    done = False  # teleop is where control goes back to

    def __init__(self, env: PlayTableEnv) -> None:
        self.env = env
        self.goal_pos, self.goal_rot = env.target_pose()
        self.gripper = 1.0

    def sync_to_target(self) -> None:
        """Make the goal (and the gripper) what the controller holds now, so taking over moves nothing."""
        self.goal_pos, self.goal_rot = self.env.target_pose()
        self.gripper = self.env.gripper_command

    def action(self) -> np.ndarray:
        """The rel action that moves the target towards the goal at the largest allowed step."""
        cfg = self.env.config
        pos, rot = self.env.target_pose()
        action = np.zeros(7)
        action[:3] = np.clip((self.goal_pos - pos) / cfg.rel_position_scale, -1.0, 1.0)
        action[3:6] = np.clip(mat_to_rotvec(self.goal_rot @ rot.T) / cfg.rel_rotation_scale, -1.0, 1.0)
        action[6] = self.gripper
        return action

    def advance(self, obs: Observation) -> Stepped:
        action = self.action()
        obs, info = self.env.step(action)
        return action, obs, info

    def finish(self) -> None:
        pass


class AgentSource:
    """An agent's rollout on a task, a step per tick; on_done gets its result (in the sim thread)."""

    name = "agent"

    def __init__(self, episode: Episode, on_done: Callable[[RolloutResult], None] | None) -> None:
        self.episode = episode
        self.on_done = on_done

    def advance(self, obs: Observation) -> Stepped | None:
        try:
            return self.episode.advance(obs)
        except Exception as exc:  # noqa: BLE001 - a bug in an agent must not stop the app's simulation
            logging.getLogger(__name__).exception("the agent failed; control goes back to teleop")
            self.episode.abort(f"{type(exc).__name__}: {exc}")
            return None

    @property
    def done(self) -> bool:
        return self.episode.result is not None

    def finish(self) -> None:
        """End the rollout (stopped unless it already ended) and report it."""
        result = self.episode.stop()
        if self.on_done is not None:
            self.on_done(result)


class SimLoop:
    """Steps an environment in real time with the active action source (teleop unless an agent acts)."""

    def __init__(self, env: PlayTableEnv) -> None:
        self.env = env
        self._commands: queue.Queue[tuple[Callable[[PlayTableEnv], Any], Future]] = queue.Queue()
        self._listeners: list[Listener] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="sim", daemon=True)
        self.teleop = Teleop(env)
        self.source: ActionSource = self.teleop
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

    # The teleop state the UI reads and sets; it lives in the Teleop source.
    @property
    def goal_pos(self) -> np.ndarray:
        return self.teleop.goal_pos

    @property
    def goal_rot(self) -> np.ndarray:
        return self.teleop.goal_rot

    @property
    def gripper(self) -> float:
        """The teleop gripper command: +1 open, -1 closed."""
        return self.teleop.gripper

    @gripper.setter
    def gripper(self, value: float) -> None:
        self.teleop.gripper = value

    @property
    def source_name(self) -> str:
        """What drives the arm now: "teleop" or "agent"."""
        return self.source.name

    def set_goal(self, pos: np.ndarray, wxyz: np.ndarray) -> None:
        """Move the teleop goal; while an agent acts, moving the gizmo stops it instead (the goal stays where
        the arm is, so it does not jump to wherever the gizmo was left)."""

        def apply(env: PlayTableEnv) -> None:
            if self.source is not self.teleop:
                self._back_to_teleop()
                return
            low, high = env.config.workspace
            self.teleop.goal_pos = np.clip(np.asarray(pos, float), low, high)
            self.teleop.goal_rot = quat_to_mat(np.asarray(wxyz, float) / np.linalg.norm(wxyz))

        self.post(apply)

    def sync_goal_to_target(self) -> None:
        """After a reset: an acting agent stops, and the goal is wherever the controller's target now is
        (called in the sim thread)."""
        self._back_to_teleop()
        self.teleop.sync_to_target()

    def run_agent(self, agent: Agent, task: Task, instruction: str, max_steps: int,
                  on_done: Callable[[RolloutResult], None] | None = None) -> Future:
        """Let the agent act on the task from the current state instead of teleop, one step per tick.

        It stops at the oracle's success, at max_steps, when it gives up or fails, or on stop_agent / a
        gizmo move; then on_done(result) runs in the sim thread and teleop takes over where the arm is.
        An agent already acting is stopped first.
        """

        def begin(env: PlayTableEnv) -> None:
            self._back_to_teleop()
            self.source = AgentSource(Episode(env, agent, task, instruction, max_steps, self.obs), on_done)

        return self.post(begin)

    def stop_agent(self) -> Future:
        """Hand control back to teleop now (the agent's on_done gets reason "stopped"); no-op under teleop."""
        return self.post(lambda env: self._back_to_teleop())

    def _back_to_teleop(self) -> None:
        source = self.source
        if source is not self.teleop:
            self.source = self.teleop
            self.teleop.sync_to_target()
            source.finish()

    def _tick(self) -> Stepped:
        """One env step with the active source; a source that is done hands over to teleop (which steps
        this tick if the source did not)."""
        stepped = self.source.advance(self.obs)
        if self.source.done:
            self._back_to_teleop()
        return stepped if stepped is not None else self.teleop.advance(self.obs)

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
            _, self.obs, info = self._tick()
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
