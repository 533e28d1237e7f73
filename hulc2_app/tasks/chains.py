"""CALVIN-style chains: 5 tasks from distinct categories whose preconditions hold step by step.

Initial states are seeded layouts; the chain is planned on the symbolic state (tasks' effects), so
sampling needs no simulation. Running a chain stops at the first subtask the oracle rejects.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from hulc2_app.sim import layout
from hulc2_app.sim.env import PlayTableEnv
from hulc2_app.tasks.catalog import CATALOG, CATEGORIES, get_task
from hulc2_app.tasks.expert import TaskRun, run_task
from hulc2_app.tasks.symbolic import SymbolicState, apply_effects, satisfied, symbolic_from_layout

CHAIN_LENGTH = 5


@dataclass
class Chain:
    """A seeded initial layout and the task names to do from it, in order."""

    scene: layout.SceneLayout
    tasks: list[str]


def _extend(rng: np.random.Generator, state: SymbolicState, length: int) -> list[str] | None:
    chain: list[str] = []
    used: set[str] = set()
    for _ in range(length):
        options = [t for t in CATALOG if t.category not in used and satisfied(state, t.requires)]
        if not options:
            return None
        # Category first, then a task in it, so that categories with many tasks don't dominate.
        categories = [c for c in CATEGORIES if any(t.category == c for t in options)]
        category = categories[int(rng.integers(len(categories)))]
        in_category = [t for t in options if t.category == category]
        task = in_category[int(rng.integers(len(in_category)))]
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
    tasks: list[str]
    runs: list[TaskRun]

    @property
    def completed(self) -> int:
        return sum(1 for _ in _while_success(self.runs))


def _while_success(runs: list[TaskRun]):
    for run in runs:
        if not run.success:
            return
        yield run


def run_chain(env: PlayTableEnv, chain: Chain, max_steps: int = 240) -> ChainResult:
    """Reset to the chain's layout and execute its tasks with the scripted expert until one fails."""
    env.reset(scene=chain.scene)
    runs: list[TaskRun] = []
    for name in chain.tasks:
        run = run_task(env, get_task(name), max_steps=max_steps)
        runs.append(run)
        if not run.success:
            break
    return ChainResult(chain.tasks, runs)


def success_rates(results: list[ChainResult], length: int = CHAIN_LENGTH) -> tuple[list[float], float]:
    """Share of chains completing at least 1..length tasks in a row, and the average length."""
    done = np.array([r.completed for r in results])
    rates = [float(np.mean(done >= k)) for k in range(1, length + 1)]
    return rates, float(done.mean()) if len(done) else 0.0


def run_chains(env: PlayTableEnv, chains: list[Chain],
               progress: Callable[[ChainResult], None] | None = None) -> list[ChainResult]:
    results = []
    for chain in chains:
        result = run_chain(env, chain)
        results.append(result)
        if progress is not None:
            progress(result)
    return results
