"""The scripted expert as an agent: the task's skill (tasks/skills.py) followed as rel actions."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from hulc2_app.agent.protocol import AgentGaveUp
from hulc2_app.errors import Hulc2Error
from hulc2_app.sim.env import PlayTableEnv
from hulc2_app.sim.observation import Observation
from hulc2_app.tasks import skills
from hulc2_app.tasks.catalog import Task
from hulc2_app.tasks.waypoints import follow


class ExpertAgent:
    """Follows the scripted skill of the task it is given; it reads the live scene, not the images.

    noise jitters the waypoints (scripted play); rng draws that noise and any free spot a skill picks.
    """

    phase = "scripted"

    def __init__(self, env: PlayTableEnv, noise: float = 0.0, rng: np.random.Generator | None = None) -> None:
        self.env = env
        self.noise = noise
        self.rng = rng
        self._task: Task | None = None
        self._actions: Iterator[np.ndarray] = iter(())
        self._steps = 0

    def reset(self, instruction: str, obs: Observation, task: Task | None = None) -> None:
        """Plan the task's skill from the current scene; the instruction is not read (the task says it all)."""
        if task is None:
            raise Hulc2Error("the scripted expert needs a catalog task, not only an instruction: choose a task")
        self._task = task
        self._actions = follow(self.env, skills.for_task(task, self.env, self.noise, self.rng))
        self._steps = 0

    def act(self, obs: Observation) -> np.ndarray:
        """The skill's next action (SkillError when the scene does not allow it)."""
        try:
            action = next(self._actions)
        except StopIteration:
            raise AgentGaveUp("the scripted skill ended without the task done") from None
        self._steps += 1
        return action

    def info(self) -> dict:
        return {"phase": self.phase, "task": self._task.name if self._task else None, "steps": self._steps}
