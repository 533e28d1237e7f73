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

import json
import time
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import numpy as np

from hulc2_app.agent.protocol import Agent
from hulc2_app.agent.rollout import rollout
from hulc2_app.errors import Hulc2Error
from hulc2_app.language import clean_instruction
from hulc2_app.policy.config import MAX_STEPS, STARTS
from hulc2_app.sim.env import PlayTableEnv
from hulc2_app.tasks.catalog import CATALOG, TASKS, Task
from hulc2_app.tasks.handover import HandoverError, approach_to_handover
from hulc2_app.tasks.start_states import sample_start

APPROACH_TRIES = 5  # start states drawn for one handover trial before it counts as failed by its approach
MAX_PARAPHRASE_BYTES = 1_000_000
MAX_PARAPHRASES = 100  # per task

# make_agent(env, seed): a fresh agent for one trial, seeded (its own draws repeat with the seed)
AgentFactory = Callable[[PlayTableEnv, int], Agent]


class EvaluationError(Hulc2Error, ValueError):
    """An evaluation that cannot run as asked (a bad setting or paraphrase file); the message says why."""


def read_paraphrases(path: str | Path) -> dict[str, list[str]]:
    """A paraphrase file: a JSON object mapping catalog task names to lists of instructions; EvaluationError
    names what is wrong with any other file."""
    path = Path(path)
    if not path.is_file():
        raise EvaluationError(f"no paraphrase file at {path}")
    size = path.stat().st_size
    if size > MAX_PARAPHRASE_BYTES:
        raise EvaluationError(f"{path} has {size} bytes; a paraphrase file may have at most {MAX_PARAPHRASE_BYTES}")
    try:
        value = json.loads(path.read_bytes().decode("utf-8"), object_pairs_hook=_no_duplicates)
    except UnicodeDecodeError:
        raise EvaluationError(f"{path} is not UTF-8 text") from None
    except json.JSONDecodeError as exc:
        raise EvaluationError(f"{path} is not valid JSON ({exc})") from None
    except EvaluationError as exc:
        raise EvaluationError(f"{path}: {exc}") from None
    try:
        return check_paraphrases(value)
    except EvaluationError as exc:
        raise EvaluationError(f"{path}: {exc}") from None


def _no_duplicates(pairs: list[tuple[str, object]]) -> dict:
    keys = [k for k, _ in pairs]
    twice = sorted({k for k in keys if keys.count(k) > 1})
    if twice:
        raise EvaluationError(f"{', '.join(map(repr, twice))} appear more than once; name each task once")
    return dict(pairs)


def check_paraphrases(value: object) -> dict[str, list[str]]:
    """The mapping task name -> instructions, checked (catalog names, 1..MAX_PARAPHRASES instructions each,
    every one a usable instruction) and with its whitespace normalised."""
    if not isinstance(value, Mapping):
        raise EvaluationError(f"paraphrases are a JSON object of task names to lists of instructions, not a "
                              f"{type(value).__name__}")
    if not value:
        raise EvaluationError("the paraphrases name no task")
    unknown = [name for name in value if name not in TASKS]
    if unknown:
        raise EvaluationError(f"unknown task names {', '.join(map(repr, unknown[:5]))}"
                              f"{' and more' if len(unknown) > 5 else ''}; the task catalog lists the known names")
    out = {}
    for name, texts in value.items():
        if not isinstance(texts, (list, tuple)) or not texts:
            raise EvaluationError(f"{name}: give a non-empty list of instructions, not {_describe(texts)}")
        if len(texts) > MAX_PARAPHRASES:
            raise EvaluationError(f"{name} has {len(texts)} instructions; at most {MAX_PARAPHRASES} per task")
        cleaned = []
        for i, text in enumerate(texts):
            if not isinstance(text, str):
                raise EvaluationError(f"{name}, instruction {i + 1}: an instruction is a string, not {_describe(text)}")
            try:
                cleaned.append(clean_instruction(text))
            except ValueError as exc:
                raise EvaluationError(f"{name}, instruction {i + 1}: {exc}") from None
        out[name] = cleaned
    return out


def _describe(value: object) -> str:
    return "an empty list" if value in ([], ()) else f"a {type(value).__name__}"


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
