"""The scripted expert on the catalog: one task from the current state, and the per-task evaluation."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from hulc2_app.agent.expert import ExpertAgent
from hulc2_app.agent.rollout import RolloutResult, StepHook, rollout
from hulc2_app.config import PlayConfig
from hulc2_app.sim.env import PlayTableEnv
from hulc2_app.tasks.catalog import CATALOG, Task
from hulc2_app.tasks.start_states import sample_start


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
