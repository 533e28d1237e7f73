"""Reset-free scripted play: feasible tasks one after another, with noise, idle motion and rests.

This is what `hulc2-app play` runs and what scripted recordings are made of. Every task's start
and end step and the oracle's verdict are logged, as a teleoperator's session would be annotated.
A policy learns from this data what it is evaluated on, so play is shaped for that: the next task is
drawn favouring those done least so far (every task gets data, not only the easy ones), and between
tasks the arm now and then rests at its home pose or near it (every evaluation starts there; without
rests no window of play would start where a rollout does) or wanders, so tasks start from many poses.
"""

from __future__ import annotations

import collections
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np

from hulc2_app.config import PlayConfig
from hulc2_app.sim import layout
from hulc2_app.sim.controller import HOME_ARM_Q
from hulc2_app.sim.env import PlayTableEnv
from hulc2_app.sim.rotations import yaw_of
from hulc2_app.tasks import skills
from hulc2_app.tasks.catalog import Task
from hulc2_app.tasks.chains import feasible
from hulc2_app.tasks.episode import RolloutResult, StepHook
from hulc2_app.tasks.expert import run_task
from hulc2_app.tasks.symbolic import SymbolicState, apply_effects, snapshot, symbolic
from hulc2_app.tasks.waypoints import Waypoint, follow


@dataclass
class PlayEvent:
    """One attempted task in the play stream."""

    task: str
    start_step: int
    end_step: int
    success: bool
    why: str | None = None  # what stopped a failed attempt, in words
    cut_short: bool = False  # play's end came before the task's own step budget (not the skill's failure)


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

    def per_task(self) -> dict[str, dict[str, int]]:
        """Per task attempted: attempts, successes, failures and attempts cut short by play's end (which say
        nothing about the skill), so a summary can name the tasks that failed."""
        out: dict[str, dict[str, int]] = {}
        for e in self.events:
            row = out.setdefault(e.task, {"attempted": 0, "succeeded": 0, "failed": 0, "cut_short": 0})
            row["attempted"] += 1
            row["succeeded" if e.success else "cut_short" if e.cut_short else "failed"] += 1
        return out

    def to_dict(self, control_hz: float) -> dict:
        return {
            "steps": self.steps,
            "simulated_seconds": self.steps / control_hz,
            "wall_seconds": self.seconds,
            "steps_per_second": self.steps / self.seconds if self.seconds else 0.0,
            "tasks_attempted": self.attempted,
            "tasks_succeeded": self.succeeded,
            "blocks_lost": self.blocks_lost,
            "failed": [e.__dict__ for e in self.events if not e.success],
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

    counts: collections.Counter[str] = collections.Counter()  # attempts per task: what is under-represented
    while report.steps < steps:
        state = symbolic(snapshot(env))
        move = choose_move(rng, state, counts, config)
        interlude = rng.random()
        if move == SET_DOWN:
            _move(env, skills.set_down(env, state.held, rng), steps - report.steps, count)
            continue
        if move is None or interlude < config.idle_probability:
            _move(env, skills.idle(env, rng), steps - report.steps, count)
            continue
        if state.held is None and interlude < config.idle_probability + config.rest_probability:
            _move(env, _rest(env, rng, config), steps - report.steps, count)
            continue
        task = move
        start = report.steps
        # Play is data, not evaluation: the skill goes on past success (release, rise) so the next
        # task starts from rest, as a teleoperator would; the event still says whether it was done.
        budget = min(config.max_task_steps, steps - report.steps)
        run = run_task(env, task, config.waypoint_noise, rng, max_steps=budget, on_step=count, finish=True)
        counts[task.name] += 1
        short = budget < config.max_task_steps
        event = PlayEvent(task.name, start, report.steps, bool(run.success),
                          None if run.success else failure_text(run, short),
                          not run.success and run.reason == "budget" and short)
        report.events.append(event)
        if on_event is not None:
            on_event(event)
    report.seconds = time.perf_counter() - started
    final = symbolic(snapshot(env))
    report.blocks_lost = [b for b in layout.BLOCKS if final.location[b] == "lost"]
    return report


def failure_text(run: RolloutResult, cut_short: bool) -> str:
    """Why an attempt failed, for people; cut_short: play's end came before the task's own step budget."""
    if run.reason == "budget":
        return (f"play ended {run.steps} steps into it" if cut_short
                else f"not done within its budget of {run.steps} steps")
    what = str(run.reason).replace("_", " ")  # "gave up", "error"
    return f"{what}: {run.error}" if run.error else what


SET_DOWN = "set_down"  # the move of play that is no catalog task: the held block put down on the table
Move = Task | Literal["set_down"]


def choose_move(rng: np.random.Generator, state: SymbolicState, counts: collections.Counter[str],
                config: PlayConfig = PlayConfig()) -> Move | None:
    """The next move of play: a feasible task, drawn favouring the tasks done least so far and those that
    open the way to them, or, with a block in hand, setting it down on the table (where rotating, pushing,
    stacking and lifting from the table need blocks). None: nothing is possible (the hand is empty and
    no task's preconditions hold)."""
    moves = _moves(state)
    if not moves:
        return None
    need = np.array([_need(after, move, counts, config.lookahead, config.lookahead_discount)
                     for move, after in moves]) ** config.balance_sharpness + 1e-12
    return moves[int(rng.choice(len(moves), p=need / need.sum()))][0]


def _moves(state: SymbolicState) -> list[tuple[Move, SymbolicState]]:
    """Each possible move and the symbolic state it leaves."""
    moves: list[tuple[Move, SymbolicState]] = [(t, apply_effects(state, t.effects)) for t in feasible(state)]
    if state.held is not None:
        block = state.held
        moves.append((SET_DOWN, replace(state, held=None, location={**state.location, block: "table"},
                                        room={**state.room, block: {1: True, -1: True}})))
    return moves


def _need(after: SymbolicState, move: Move, counts: collections.Counter[str], depth: int, discount: float) -> float:
    """How much a move serves the tasks done least: a task's own need is 1 / (1 + its count); a move's is
    the larger of that and, discounted, the need of the best move it makes possible within depth more."""
    own = 0.0 if move == SET_DOWN else 1.0 / (1 + counts[move.name])
    if depth == 0:
        return own
    later = [_need(next_state, next_move, counts, depth - 1, discount) for next_move, next_state in _moves(after)
             if next_move is not move]
    return max(own, discount * max(later, default=0.0))


def home_pose(env: PlayTableEnv) -> tuple[np.ndarray, float]:
    """The TCP position and hand yaw of the robot's home posture, where resets and evaluations start."""
    pos, rot = env.controller.tcp_pose(HOME_ARM_Q)
    return pos, yaw_of(rot)


def _rest(env: PlayTableEnv, rng: np.random.Generator, config: PlayConfig) -> Iterator[Waypoint]:
    """Up, then to the home pose or a neutral pose near it, and a pause there (a teleoperator's rest)."""
    yield from skills.rise(env)
    pos, yaw = home_pose(env)
    if rng.random() >= config.home_share:
        pos = pos + rng.uniform(-1.0, 1.0, 3) * config.neutral_spread
        yaw += float(rng.uniform(-0.4, 0.4))
    yield Waypoint(pos, yaw, env.gripper_command, tolerance=0.01, speed=float(rng.uniform(0.4, 0.8)),
                   wait=int(rng.integers(*config.rest_steps)))


def _move(env: PlayTableEnv, waypoints: Iterator[Waypoint], budget: int, count: StepHook) -> None:
    """Follow the waypoints for at most budget steps, counting each step."""
    for n, action in enumerate(follow(env, waypoints)):
        if n >= budget:
            break
        obs, info = env.step(action)
        count(action, obs, info)
