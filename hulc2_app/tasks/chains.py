"""CALVIN-style chains: 5 tasks from distinct categories whose preconditions hold step by step.

Initial states are seeded layouts; the chain is planned on the symbolic state (tasks' effects), so
sampling needs no simulation. Running a chain gives any agent each subtask's instruction in turn and
stops at the first subtask the oracle does not see done within its step budget (CALVIN's protocol).
"""

from __future__ import annotations

from collections.abc import Callable, Collection, Sequence
from dataclasses import dataclass

import numpy as np

from hulc2_app.sim import layout
from hulc2_app.sim.env import PlayTableEnv
from hulc2_app.tasks.catalog import CATALOG, CATEGORIES, Task, get_task
from hulc2_app.tasks.episode import Agent, RolloutResult, rollout
from hulc2_app.tasks.expert import ExpertAgent
from hulc2_app.tasks.symbolic import SymbolicState, apply_effects, satisfied, symbolic_from_layout

# how one subtask of a chain is tried: the rollout's result (run_chain's default: the agent with the catalog wording)
Attempt = Callable[[Task], RolloutResult]
CHAIN_LENGTH = 5
SUBTASK_STEPS = 240  # step budget per subtask: 16 s at 15 Hz (CALVIN gives 360 steps at 30 Hz, 12 s)


@dataclass
class Chain:
    """A seeded initial layout and the task names to do from it, in order."""

    scene: layout.SceneLayout
    tasks: list[str]


def feasible(state: SymbolicState, exclude_categories: Collection[str] = ()) -> list[Task]:
    """The catalog tasks whose preconditions hold in the state, outside the excluded categories."""
    return [t for t in CATALOG if t.category not in exclude_categories and satisfied(state, t.requires)]


def choose_task(rng: np.random.Generator, state: SymbolicState,
                exclude_categories: Collection[str] = ()) -> Task | None:
    """A random task whose preconditions hold: a category uniformly, then a task in it (None: nothing).

    Category first, so that categories with many tasks (lift: 15) do not dominate; play and chains both
    draw their next task here.
    """
    options = feasible(state, exclude_categories)
    if not options:
        return None
    categories = [c for c in CATEGORIES if any(t.category == c for t in options)]
    category = categories[int(rng.integers(len(categories)))]
    in_category = [t for t in options if t.category == category]
    return in_category[int(rng.integers(len(in_category)))]


def _extend(rng: np.random.Generator, state: SymbolicState, length: int) -> list[str] | None:
    chain: list[str] = []
    used: set[str] = set()
    for _ in range(length):
        task = choose_task(rng, state, used)
        if task is None:
            return None
        chain.append(task.name)
        used.add(task.category)
        state = apply_effects(state, task.effects)
    return chain


def sample_chains(count: int, seed: int, length: int = CHAIN_LENGTH) -> list[Chain]:
    """count chains, reproducible from seed (the same seed always gives the same list)."""
    rng = np.random.default_rng(seed)
    chains: list[Chain] = []
    while len(chains) < count:
        scene = layout.sample_layout(rng)
        tasks = _extend(rng, symbolic_from_layout(scene), length)
        if tasks is not None:
            chains.append(Chain(scene, tasks))
    return chains


@dataclass
class ChainResult:
    """A chain's tasks and the rollouts of those attempted (the last one failed unless all succeeded)."""

    tasks: list[str]
    runs: list[RolloutResult]

    @property
    def completed(self) -> int:
        """Subtasks done in a row from the start."""
        return next((i for i, run in enumerate(self.runs) if not run.success), len(self.runs))


def instruction_for(task: Task, held_out: bool = False) -> str:
    """The catalog paraphrase a subtask is given in: the first training one, or the held-out evaluation one."""
    return task.eval[0] if held_out else task.train[0]


def default_attempt(env: PlayTableEnv, agent: Agent | None = None, max_steps: int = SUBTASK_STEPS,
                    held_out: bool = False) -> Attempt:
    """How a subtask is tried unless told otherwise (chains, plans): the agent (the scripted expert unless
    given) rolled out from the current state with the task's catalog paraphrase for max_steps."""
    actor = ExpertAgent(env) if agent is None else agent
    return lambda task: rollout(env, actor, task, instruction_for(task, held_out), max_steps)


def run_chain(env: PlayTableEnv, chain: Chain, agent: Agent | None = None, max_steps: int = SUBTASK_STEPS,
              held_out: bool = False, attempt: Attempt | None = None) -> ChainResult:
    """Reset to the chain's layout and try its subtasks in turn until one fails. attempt(task) tries one
    (the benchmark's: its own wording, recording and diagnosis); by default the agent (the scripted expert
    unless given) is rolled out with the catalog paraphrase for max_steps."""
    attempt = attempt or default_attempt(env, agent, max_steps, held_out)
    env.reset(scene=chain.scene)
    runs: list[RolloutResult] = []
    for name in chain.tasks:
        run = attempt(get_task(name))
        runs.append(run)
        if not run.success:
            break
    return ChainResult(chain.tasks, runs)


def success_rates(results: Sequence[ChainResult | int], length: int = CHAIN_LENGTH) -> tuple[list[float], float]:
    """Share of chains completing at least 1..length tasks in a row, and the average length (of chain
    results, or of the numbers of subtasks they completed)."""
    done = np.array([r if isinstance(r, int) else r.completed for r in results])
    rates = [float(np.mean(done >= k)) for k in range(1, length + 1)]
    return rates, float(done.mean()) if len(done) else 0.0


def run_chains(env: PlayTableEnv, chains: list[Chain], agent: Agent | None = None, held_out: bool = False,
               progress: Callable[[ChainResult], None] | None = None) -> list[ChainResult]:
    """Run every chain with the same agent (default: the scripted expert); progress gets each result."""
    results = []
    for chain in chains:
        result = run_chain(env, chain, agent, held_out=held_out)
        results.append(result)
        if progress is not None:
            progress(result)
    return results
