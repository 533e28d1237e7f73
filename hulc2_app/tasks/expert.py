"""Running the scripted expert: one task from a state, and the per-task evaluation of the catalog."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np

from hulc2_app.config import PlayConfig
from hulc2_app.sim.env import PlayTableEnv
from hulc2_app.tasks import skills
from hulc2_app.tasks.catalog import CATALOG, Task
from hulc2_app.tasks.oracle import task_done
from hulc2_app.tasks.start_states import sample_start
from hulc2_app.tasks.symbolic import snapshot
from hulc2_app.tasks.waypoints import follow

StepHook = Callable[[np.ndarray, dict, object], None]


@dataclass
class TaskRun:
    """The outcome of one scripted attempt at a task."""

    task: str
    success: bool
    steps: int
    error: str | None = None


def expert_actions(env: PlayTableEnv, task: Task, noise: float = 0.0,
                   rng: np.random.Generator | None = None) -> Iterator[np.ndarray]:
    """Rel actions of the task's scripted skill, computed as the scene evolves."""
    return follow(env, skills.for_task(task, env, noise, rng))


def run_task(env: PlayTableEnv, task: Task, noise: float = 0.0, rng: np.random.Generator | None = None,
             max_steps: int = PlayConfig.max_task_steps, on_step: StepHook | None = None) -> TaskRun:
    """Execute the task's skill from the current state; the oracle judges the end state."""
    start = snapshot(env)
    steps = 0
    try:
        for action in expert_actions(env, task, noise, rng):
            obs, info = env.step(action)
            steps += 1
            if on_step is not None:
                on_step(action, obs, info)
            if steps >= max_steps:
                break
    except skills.SkillError as exc:
        return TaskRun(task.name, False, steps, str(exc))
    return TaskRun(task.name, task_done(task, start, snapshot(env)), steps)


def evaluate_expert(env: PlayTableEnv, trials: int, seed: int, tasks: tuple[Task, ...] = CATALOG,
                    progress: Callable[[TaskRun], None] | None = None) -> dict[str, list[TaskRun]]:
    """Each task's skill from `trials` seeded valid start states."""
    results: dict[str, list[TaskRun]] = {}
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
