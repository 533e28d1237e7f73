"""Episodes: what anything that acts on the play table implements, and one agent on one task from the current
state, judged by the oracle after every step.

An agent (the scripted expert, tasks/expert.py; the learned ones, agent/) is reset with an instruction (and
the task, which only the scripted expert may use) and then asked for one rel action per observation. When
it has nothing left to do it raises AgentGaveUp; the episode, not the agent, decides success, by asking the
oracle after every step.

CALVIN's protocol: a subtask ends at the first step the oracle says done, or when its step budget is
spent. `Episode` is that bookkeeping a step at a time, so the same code serves `rollout` (a loop,
headless) and the app's sim thread (one step per 15 Hz tick). Steps an agent takes in its APPROACH phase
(HULC++'s model-based controller bringing the hand near the object) do not count against the budget, as in
the HULC++ paper; they are counted apart. The agent bounds its approach itself.

It lives with the tasks, below every agent, so the task layer (chains, scripted play, the handover states)
runs episodes without knowing any learned agent.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np

from hulc2_app.errors import Hulc2Error
from hulc2_app.sim.env import PlayTableEnv, StepInfo
from hulc2_app.sim.observation import Observation
from hulc2_app.tasks.catalog import Task
from hulc2_app.tasks.oracle import task_done
from hulc2_app.tasks.symbolic import snapshot


class AgentGaveUp(Hulc2Error):
    """Raised by Agent.act when the agent has no further action for its instruction (the message says why)."""


class Agent(Protocol):
    """Acts on the play table towards an instruction, one 7-D rel action in [-1, 1] per observation."""

    def reset(self, instruction: str, obs: Observation, task: Task | None = None) -> None:
        """Start on a new instruction from the current observation (task: for agents that need it)."""
        ...

    def act(self, obs: Observation) -> np.ndarray:
        """The next rel action; raises AgentGaveUp when there is none, Hulc2Error when it cannot act."""
        ...

    @property
    def phase(self) -> str:
        """What drives the arm now, for the status line and the results ("scripted", "learned", ...)."""
        ...

    def info(self) -> dict:
        """A few JSON-friendly facts about the agent's current state, for display."""
        ...


StepHook = Callable[[np.ndarray, Observation, StepInfo], None]
Failure = Literal["budget", "gave_up", "error", "stopped"]
APPROACH = "approach"  # the phase whose steps the budget does not count


@dataclass
class RolloutResult:
    """How one attempt at a task went."""

    task: str
    instruction: str
    success: bool
    steps: int
    reason: Failure | None = None  # why it failed: budget spent, agent gave up, an error, or stopped by the user
    error: str | None = None  # the agent's or the skill's message when it gave up or failed
    phase: str = ""  # the agent's phase at the end ("scripted", ...)
    approach_steps: int = 0  # steps in the approach phase, outside `steps` and the budget


class Episode:
    """An agent working on a task, advanced one step at a time; `result` is set once it is over.

    finish: after success keep stepping until the agent stops by itself or the budget ends (scripted
    play: the skill releases the block and rises, so the next task starts from rest); still a success.
    approach_images: render the cameras on approach steps; headless nobody looks at them, and rendering is
    most of a step's time on a CPU (the agent renders the state it hands over in).
    """

    def __init__(self, env: PlayTableEnv, agent: Agent, task: Task, instruction: str, max_steps: int,
                 obs: Observation, finish: bool = False, approach_images: bool = True) -> None:
        if max_steps < 1:
            raise Hulc2Error(f"a rollout needs a step budget of at least 1 step, not {max_steps}")
        self.env, self.agent, self.task, self.instruction = env, agent, task, instruction
        self.max_steps, self.finish, self.approach_images = max_steps, finish, approach_images
        self.start = snapshot(env)
        self.steps = 0
        self.approach_steps = 0
        self.succeeded = False
        self.result: RolloutResult | None = None
        try:
            agent.reset(instruction, obs, task)
        except Hulc2Error as exc:
            self._end("error", str(exc))

    def advance(self, obs: Observation) -> tuple[np.ndarray, Observation, StepInfo] | None:
        """Let the agent act on obs and step the env: (action, observation, info), or None once over."""
        if self.result is not None:
            return None
        try:
            action = self.agent.act(obs)
            images = self.approach_images or self.agent.phase != APPROACH
            with contextlib.nullcontext() if images else self.env.without_images():
                obs, info = self.env.step(action)  # an invalid action raises ActionError and changes nothing
        except AgentGaveUp as exc:
            self._end("gave_up", str(exc))
            return None
        except Hulc2Error as exc:  # a skill that cannot go on, an invalid action, a model that fails
            self._end("error", str(exc))
            return None
        if self.agent.phase == APPROACH:  # the phase that produced this action
            self.approach_steps += 1
        else:
            self.steps += 1
        if not self.succeeded and task_done(self.task, self.start, snapshot(self.env)):
            self.succeeded = True
            if not self.finish:
                self._end(None)
        if self.result is None and self.steps >= self.max_steps:
            self._end("budget")
        return action, obs, info

    def stop(self) -> RolloutResult:
        """End it now (the user took control back); a success already seen stays one."""
        return self.result if self.result is not None else self._end("stopped")

    def abort(self, error: str) -> RolloutResult:
        """End it as failed by an error outside the agent's contract (a bug), said in `error`."""
        return self.result if self.result is not None else self._end("error", error)

    def _end(self, reason: Failure | None, error: str | None = None) -> RolloutResult:
        if self.succeeded:  # what happens after success (finish) does not undo it
            reason, error = None, None
        self.result = RolloutResult(self.task.name, self.instruction, self.succeeded, self.steps, reason, error,
                                    self.agent.phase, self.approach_steps)
        return self.result


def rollout(env: PlayTableEnv, agent: Agent, task: Task, instruction: str, max_steps: int,
            on_step: StepHook | None = None, finish: bool = False, approach_images: bool = True,
            on_start: Callable[[Observation], None] | None = None) -> RolloutResult:
    """Run the agent on the task from the current state until the oracle says done or max_steps.

    on_start(first observation) once the agent is reset, on_step(action, observation after it, info) after
    every step (recording, display); approach_images as in Episode.
    """
    obs = env.observe()
    episode = Episode(env, agent, task, instruction, max_steps, obs, finish, approach_images)
    if on_start is not None:
        on_start(obs)
    while (stepped := episode.advance(obs)) is not None:
        action, obs, info = stepped
        if on_step is not None:
            on_step(action, obs, info)
    assert episode.result is not None  # advance() returns None only once the result is set
    return episode.result
