"""Reset-free scripted play: random feasible tasks one after another, with noise and idle motion.

This is what `hulc2-app play` runs and what scripted recordings are made of. Every task's start
and end step and the oracle's verdict are logged, as a teleoperator's session would be annotated.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from hulc2_app.agent.rollout import StepHook
from hulc2_app.config import PlayConfig
from hulc2_app.sim import layout
from hulc2_app.sim.env import PlayTableEnv
from hulc2_app.tasks import skills
from hulc2_app.tasks.chains import choose_task
from hulc2_app.tasks.expert import run_task
from hulc2_app.tasks.symbolic import SymbolicState, snapshot, symbolic
from hulc2_app.tasks.waypoints import follow


@dataclass
class PlayEvent:
    """One attempted task in the play stream."""

    task: str
    start_step: int
    end_step: int
    success: bool


@dataclass
class PlayReport:
    steps: int = 0
    seconds: float = 0.0
    events: list[PlayEvent] = field(default_factory=list)
    blocks_lost: list[str] = field(default_factory=list)

    @property
    def attempted(self) -> int:
        return len(self.events)

    @property
    def succeeded(self) -> int:
        return sum(e.success for e in self.events)

    def to_dict(self, control_hz: float) -> dict:
        return {
            "steps": self.steps,
            "simulated_seconds": self.steps / control_hz,
            "wall_seconds": self.seconds,
            "steps_per_second": self.steps / self.seconds if self.seconds else 0.0,
            "tasks_attempted": self.attempted,
            "tasks_succeeded": self.succeeded,
            "blocks_lost": self.blocks_lost,
            "events": [e.__dict__ for e in self.events],
        }


def scripted_play(env: PlayTableEnv, steps: int, seed: int, config: PlayConfig = PlayConfig(),
                  on_step: StepHook | None = None, on_event: Callable[[PlayEvent], None] | None = None,
                  on_reset: Callable[[dict], None] | None = None) -> PlayReport:
    """Run scripted play for a number of control steps from a seeded layout, without resets.

    on_reset gets the first observation, on_step(action, observation after it, info) every step.
    """
    rng = np.random.default_rng(seed)
    first = env.reset(seed=seed)
    if on_reset is not None:
        on_reset(first)
    report = PlayReport()
    started = time.perf_counter()

    def count(action, obs, info):
        report.steps += 1
        if on_step is not None:
            on_step(action, obs, info)

    while report.steps < steps:
        state = symbolic(snapshot(env))
        task = choose_task(rng, state)
        if task is None or rng.random() < config.idle_probability:
            _loose_motion(env, rng, state, task is None, steps - report.steps, count)
            continue
        start = report.steps
        # Play is data, not evaluation: the skill goes on past success (release, rise) so the next
        # task starts from rest, as a teleoperator would; the event still says whether it was done.
        run = run_task(env, task, config.waypoint_noise, rng,
                       max_steps=min(config.max_task_steps, steps - report.steps), on_step=count, finish=True)
        event = PlayEvent(task.name, start, report.steps, bool(run.success))
        report.events.append(event)
        if on_event is not None:
            on_event(event)
    report.seconds = time.perf_counter() - started
    final = symbolic(snapshot(env))
    report.blocks_lost = [b for b in layout.BLOCKS if final.location[b] == "lost"]
    return report


def _loose_motion(env: PlayTableEnv, rng: np.random.Generator, state: SymbolicState, stuck: bool,
                  budget: int, count: StepHook) -> None:
    """Idle wandering; when nothing is feasible with a block in hand, set it down on the table."""
    if stuck and state.held is not None:
        waypoints = skills.set_down(env, state.held, rng)
    else:
        waypoints = skills.idle(env, rng)
    for n, action in enumerate(follow(env, waypoints)):
        if n >= budget:
            break
        obs, info = env.step(action)
        count(action, obs, info)
