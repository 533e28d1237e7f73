"""Why a subtask failed, in the terms a researcher debugs HULC++ in: the affordance model pointed elsewhere,
the model-based controller could not reach its target, or the learned policy ran out of steps.

The yardstick for the affordance is the scripted skill's handover point for the task in the state the
subtask started from (tasks/handover.py): where the expert's own approach would have brought the hand, and
the kind of state the policy learnt to finish from. It is planned from the start state without moving
anything, so for a skill that would first set a held block down it is where the block stood then.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hulc2_app.errors import Hulc2Error
from hulc2_app.sim.env import PlayTableEnv
from hulc2_app.tasks import skills
from hulc2_app.tasks.catalog import Task
from hulc2_app.tasks.handover import REACHED

# m: the approach's target this far from the scripted handover point is a miss. The policy learnt to finish
# from within a few centimetres of it (the HULC++ offset lands a median 2.3 cm away when the model is right)
AFFORDANCE_MISS = 0.05
CAUSES = ("affordance", "unreachable", "budget", "gave_up", "error", "stopped")


@dataclass(frozen=True)
class Yardstick:
    """Where the scripted skill would hand over for a task, in the world and in the static image."""

    point: np.ndarray  # (3,) the handover waypoint
    pixel: np.ndarray  # (u, v) of the point minus the approach offset: the interaction point the model should find


def scripted_handover(env: PlayTableEnv, task: Task, offset: np.ndarray) -> Yardstick | None:
    """The task's scripted handover point from the current state, None where the skill cannot plan one (its
    preconditions fail, or its kind marks none). Moves nothing."""
    try:
        point = next((w.pos for w in skills.for_task(task, env, 0.0, np.random.default_rng(0)) if w.handover), None)
    except Hulc2Error:
        return None
    if point is None:
        return None
    point = np.clip(point, *env.config.workspace)
    pixel = env.camera_calibrations()["static"].project(point - offset)[:2]
    return Yardstick(point, pixel)


def diagnose(reason: str | None, error: str | None, max_steps: int, info: dict, yardstick: Yardstick | None) -> tuple[str, str]:
    """(cause, a sentence) for a failed subtask: the agent's report (info(): its prediction and how far its
    approach ended from the target) against the yardstick. An affordance miss comes first (everything after
    it starts from the wrong place), then an unreachable target, then the rollout's own reason."""
    prediction = info.get("prediction")
    if prediction is not None and yardstick is not None:
        miss = float(np.linalg.norm(np.asarray(prediction["target"]) - yardstick.point))
        if miss > AFFORDANCE_MISS:
            pixels = float(np.linalg.norm(np.asarray(prediction["pixel"]) - yardstick.pixel))
            return "affordance", f"the affordance missed by {pixels:.0f} px ({100 * miss:.0f} cm from the handover point)"
    left = info.get("approach_left_m")
    if left is not None and left > REACHED:
        return "unreachable", f"the model-based approach stopped {100 * left:.0f} cm short of its target"
    if reason == "budget":
        return "budget", f"it ran out of its {max_steps} steps before the oracle saw the task done"
    if reason == "gave_up":
        return "gave_up", f"the agent gave up: {error}"
    if reason == "stopped":
        return "stopped", "stopped by the user"
    return "error", f"the agent failed: {error}"
