"""The scripted expert on the catalog: the task's skill as an agent (ExpertAgent), one task from the current
state, and the per-task evaluation."""

from __future__ import annotations

from collections.abc import Callable, Iterator

import numpy as np

from hulc2_app.config import PlayConfig
from hulc2_app.errors import Hulc2Error
from hulc2_app.sim.env import PlayTableEnv
from hulc2_app.sim.observation import Observation
from hulc2_app.tasks import skills
from hulc2_app.tasks.catalog import CATALOG, Task
from hulc2_app.tasks.episode import AgentGaveUp, RolloutResult, StepHook, rollout
from hulc2_app.tasks.start_states import sample_start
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


def run_task(env: PlayTableEnv, task: Task, noise: float = 0.0, rng: np.random.Generator | None = None,
             max_steps: int = PlayConfig.max_task_steps, on_step: StepHook | None = None,
             finish: bool = False) -> RolloutResult:
    """The task's scripted skill from the current state, until the oracle says done (finish: see Episode)."""
    return rollout(env, ExpertAgent(env, noise, rng), task, task.train[0], max_steps, on_step, finish)


def evaluate_expert(env: PlayTableEnv, trials: int, seed: int, tasks: tuple[Task, ...] = CATALOG,
                    progress: Callable[[RolloutResult], None] | None = None) -> dict[str, list[RolloutResult]]:
    """Each task's skill from `trials` seeded valid start states."""
    results: dict[str, list[RolloutResult]] = {}
    for index, task in enumerate(tasks):
        runs = []
        for trial in range(trials):
            rng = np.random.default_rng([seed, index, trial])
            env.reset(scene=sample_start(task, rng))
            run = run_task(env, task)
            runs.append(run)
            if progress is not None:
                progress(run)
        results[task.name] = runs
    return results
