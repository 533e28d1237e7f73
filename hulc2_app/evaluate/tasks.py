"""Rollout evaluation of any agent on single tasks (`evaluate policy`): CALVIN's protocol on our table.

Each task is tried from `trials` seeded valid start states (tasks/start_states.py), from `home` (the
catalog's start states as they are, the robot at home: HULC's protocol) or from `handover` (the
scripted skill's approach first, tasks/handover.py: the state in which the HULC++ agent hands over,
which isolates what the policy itself can do). The instruction is the task's held-out paraphrase (or
one from a paraphrase file, so anyone can try wordings we never wrote); the oracle is asked after every
step and a trial succeeds at the first step it holds, within a budget of 180 steps (CALVIN's 12 s, at
15 Hz). Trial k of a task draws its start state and the agent's seed from (seed, the task's place in
the catalog, k), so a trial's outcome does not depend on which other tasks or how many trials run.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable, Mapping, Sequence

import numpy as np

from hulc2_app.agent.kinds import AgentFactory
from hulc2_app.evaluate.paraphrases import EvaluationError, check_paraphrases
from hulc2_app.policy.config import MAX_STEPS, STARTS
from hulc2_app.sim.env import PlayTableEnv
from hulc2_app.tasks.catalog import CATALOG, Task
from hulc2_app.tasks.episode import rollout
from hulc2_app.tasks.handover import HandoverError, approach_to_handover
from hulc2_app.tasks.start_states import sample_start

APPROACH_TRIES = 5  # start states drawn for one handover trial before it counts as failed by its approach


def evaluate_policy(make_agent: AgentFactory, tasks: Sequence[Task] | None = None, trials: int = 10, seed: int = 0,
                    start: str = "home", paraphrases: Mapping[str, Sequence[str]] | None = None,
                    max_steps: int = MAX_STEPS, progress: Callable[[dict], None] | None = None,
                    env: PlayTableEnv | None = None) -> dict:
    """Each task (default: the catalog) from `trials` seeded start states, the agent made for each trial by
    make_agent(env, seed); progress(trial record) after each. Returns per-task and overall success, the
    median steps to success, the failure reasons, every trial and the wall time. Trial k of a task uses the
    k-th paraphrase of its list (cycling), else the task's held-out paraphrase. `env` must render for
    agents that look at images; by default a rendering env is made (and closed)."""
    tasks = tuple(CATALOG if tasks is None else tasks)
    if not tasks:
        raise EvaluationError("no tasks to evaluate")
    if isinstance(trials, bool) or not isinstance(trials, int) or trials < 1:
        raise EvaluationError(f"the number of trials per task must be a whole number of at least 1, not {trials!r}")
    if isinstance(max_steps, bool) or not isinstance(max_steps, int) or max_steps < 1:
        raise EvaluationError(f"the step budget must be a whole number of at least 1, not {max_steps!r}")
    if start not in STARTS:
        raise EvaluationError(f"unknown start {start!r}; choose one of {', '.join(STARTS)}")
    wordings = check_paraphrases(paraphrases) if paraphrases is not None else {}
    own_env = env is None
    env = PlayTableEnv() if env is None else env
    started = time.perf_counter()
    records = []
    try:
        for task in tasks:
            for trial in range(trials):
                texts = wordings.get(task.name) or task.eval[:1]
                record = _trial(env, make_agent, task, trial, seed, start, texts[trial % len(texts)], max_steps)
                records.append(record)
                if progress is not None:
                    progress(record)
    finally:
        if own_env:
            env.close()
    return _summary(records, tasks, trials, seed, start, max_steps, time.perf_counter() - started)


def _trial(env: PlayTableEnv, make_agent: AgentFactory, task: Task, trial: int, seed: int, start: str,
           instruction: str, max_steps: int) -> dict:
    """One seeded trial: a start state (and the approach, for handover starts), then the agent's rollout."""
    rng = np.random.default_rng([seed, CATALOG.index(task), trial])
    record = {"task": task.name, "trial": trial, "instruction": instruction}
    approach_error = None
    for attempt in range(APPROACH_TRIES if start == "handover" else 1):
        env.reset(scene=sample_start(task, rng))
        if start == "home":
            break
        try:
            with env.without_images():  # the policy sees the handover state, not the approach
                handover = approach_to_handover(env, task, rng)
        except HandoverError as exc:
            approach_error = str(exc)
            continue
        record.update(approach_steps=handover.steps, approach_tries=attempt + 1)
        break
    else:  # no start state let the approach reach its handover
        return {**record, "success": False, "steps": 0, "reason": "approach", "error": approach_error}
    agent = make_agent(env, int(rng.integers(2**31)))
    result = rollout(env, agent, task, instruction, max_steps)
    return {**record, "success": result.success, "steps": result.steps, "reason": result.reason,
            "error": result.error}


def _summary(records: list[dict], tasks: tuple[Task, ...], trials: int, seed: int, start: str, max_steps: int,
             wall_s: float) -> dict:
    per_task = {}
    for task in tasks:
        runs = [r for r in records if r["task"] == task.name]
        successes = [r["steps"] for r in runs if r["success"]]
        per_task[task.name] = {
            "successes": len(successes), "trials": len(runs), "rate": len(successes) / len(runs),
            "median_steps": float(np.median(successes)) if successes else None,
            "failures": dict(Counter(r["reason"] for r in runs if not r["success"])),
        }
    steps = [r["steps"] for r in records if r["success"]]
    return {
        "start": start, "seed": seed, "trials_per_task": trials, "max_steps": max_steps,
        "successes": len(steps), "runs": len(records), "overall_rate": len(steps) / len(records),
        "median_steps": float(np.median(steps)) if steps else None,
        "failures": dict(Counter(r["reason"] for r in records if not r["success"])),
        "tasks": per_task, "trials": records, "wall_s": wall_s,
    }
