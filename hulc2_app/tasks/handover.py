"""Handover start states: the scripted skill's approach, stopped where the HULC++ agent hands over.

HULC++ moves the hand near the object with a model-based controller and lets the learned policy do
the interaction from there. Starting a policy from that state (`evaluate policy --start handover`)
measures what the policy itself can do, apart from getting there. Each skill marks the waypoint where
its approach ends (`Waypoint.handover`: 6 cm above a block to grasp, 5 cm above where a held block is
released, beside a block to push, at the drawer's handle, beside the door's knob, 3 cm above a button);
the approach is the skill followed up to and through that waypoint, and nothing after it.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from hulc2_app.errors import Hulc2Error
from hulc2_app.sim.env import PlayTableEnv
from hulc2_app.tasks import skills
from hulc2_app.tasks.catalog import Task
from hulc2_app.tasks.episode import StepHook
from hulc2_app.tasks.oracle import task_done
from hulc2_app.tasks.symbolic import snapshot
from hulc2_app.tasks.waypoints import Waypoint, follow

MAX_APPROACH_STEPS = 400  # the longest approach (set a held block down first, then cross the table) takes ~200
# m: the hand must end this close to the handover waypoint. A drawer open beyond 18 cm puts its handle
# within 3 cm of the workspace's edge, so the hand comes down on the handle 2-3 cm from the waypoint.
REACHED = 0.03


class HandoverError(Hulc2Error, RuntimeError):
    """The approach could not bring the hand to its handover state; the message says why."""


@dataclass(frozen=True)
class Handover:
    """Where an approach ended: the steps it took and the hand's distance to its handover waypoint."""

    task: str
    steps: int
    tcp: np.ndarray  # (3,) the TCP position at the handover
    target: np.ndarray  # (3,) the handover waypoint
    distance: float  # m, TCP to target


def approach_to_handover(env: PlayTableEnv, task: Task, rng: np.random.Generator | None = None,
                         noise: float = 0.0, max_steps: int = MAX_APPROACH_STEPS,
                         on_step: StepHook | None = None) -> Handover:
    """Run the task's scripted skill from the current state through its approach only (on_step as in
    rollout()); HandoverError if the skill marks no handover, runs past max_steps, stops short of its
    handover waypoint, or the oracle already sees the task done there."""
    start = snapshot(env)
    marked: list[Waypoint] = []
    steps = 0
    for action in follow(env, _through_handover(skills.for_task(task, env, noise, rng), marked)):
        if steps >= max_steps:
            raise HandoverError(f"the approach of {task.name} took more than {max_steps} steps")
        obs, info = env.step(action)
        steps += 1
        if on_step is not None:
            on_step(action, obs, info)
    if not marked:
        raise HandoverError(f"the scripted skill of {task.name} (kind {task.kind}) marks no handover waypoint")
    tcp = env.tcp_pose()[0]
    target = np.clip(marked[0].pos, *env.config.workspace)  # where follow() takes it to
    distance = float(np.linalg.norm(tcp - target))
    if distance > REACHED:
        raise HandoverError(f"the approach of {task.name} stopped {100 * distance:.1f} cm from its handover "
                            f"point (blocked by contact or a joint limit)")
    if task_done(task, start, snapshot(env)):
        raise HandoverError(f"{task.name} was already done by its approach; the handover must come before it")
    return Handover(task.name, steps, tcp, target, distance)


def _through_handover(waypoints: Iterator[Waypoint], marked: list[Waypoint]) -> Iterator[Waypoint]:
    """The waypoints up to and including the first handover one (appended to marked), then none."""
    for waypoint in waypoints:
        yield waypoint
        if waypoint.handover:
            marked.append(waypoint)
            return
