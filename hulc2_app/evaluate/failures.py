"""Why a subtask failed, in the terms a researcher debugs HULC++ in: the affordance model pointed elsewhere,
the model-based controller could not reach its target, or the learned policy ran out of steps.

The yardstick for the affordance is what a label would have said for this start state: the scripted
skill is run from it (physics only, the state restored afterwards) and the interaction it is about is
found exactly as the labels find one in play (annotate/labels.py: a grasp, a press or a release, the
window's own). The model's predicted point is compared with that interaction's point.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hulc2_app.annotate.labels import find_interactions, window_interaction
from hulc2_app.errors import Hulc2Error
from hulc2_app.sim.env import PlayTableEnv
from hulc2_app.sim.observation import Frame
from hulc2_app.tasks import skills
from hulc2_app.tasks.catalog import Task
from hulc2_app.tasks.handover import REACHED
from hulc2_app.tasks.waypoints import follow

# m: a predicted point this far from the expert's interaction point is a miss (the labels the model learnt
# from lie within about a centimetre of it; the policy finishes from a few centimetres off, not more)
AFFORDANCE_MISS = 0.04
MAX_EXPERT_STEPS = 600  # the longest skill (a held block set down first, then across the table) takes ~300
CAUSES = ("affordance", "unreachable", "budget", "gave_up", "error", "stopped")


@dataclass(frozen=True)
class Yardstick:
    """Where the scripted expert interacts for a task from a start state, in the world and the static image."""

    point: np.ndarray  # (3,) the TCP at the interaction
    pixel: np.ndarray  # (u, v) of it in the 200x200 static image
    kind: str  # grasp, press or release


def expert_interaction(env: PlayTableEnv, task: Task) -> Yardstick | None:
    """The interaction the scripted skill makes for the task from the current state (None: the skill cannot
    run here, or makes none). The env is stepped without images and put back exactly as it was."""
    state = env.get_state()
    frames: list[Frame] = []
    try:
        with env.without_images():
            obs = env.observe()
            for action in follow(env, skills.for_task(task, env, 0.0, np.random.default_rng(0))):
                if len(frames) >= MAX_EXPERT_STEPS:
                    break
                frames.append({"rel": action, "state": obs["state"], "robot_obs": obs["robot_obs"]})
                obs, _ = env.step(action)
            found = list(find_interactions(frames, env)) if frames else []
    except Hulc2Error:
        found = []
    finally:
        env.set_state(state)
    # from frame 0 on: a block held at the start reads as a grasp at frame 0, which is not this task's
    interaction = window_interaction(found, 0, len(frames), task=task.name) if found else None
    if interaction is None:
        return None
    pixel = env.camera_calibrations()["static"].project(interaction.point)[:2]
    return Yardstick(interaction.point, pixel, interaction.kind)


def affordance_miss(prediction: dict | None, yardstick: Yardstick | None) -> tuple[float, float] | None:
    """(pixels, metres) from the predicted point to the expert's interaction point; None without either."""
    if prediction is None or yardstick is None:
        return None
    return (float(np.linalg.norm(np.asarray(prediction["pixel"]) - yardstick.pixel)),
            float(np.linalg.norm(np.asarray(prediction["world"]) - yardstick.point)))


def diagnose(reason: str | None, error: str | None, max_steps: int, info: dict, yardstick: Yardstick | None) -> tuple[str, str]:
    """(cause, a sentence) for a failed subtask: the agent's report (info(): its prediction and how far its
    approach ended from the target) against the expert's interaction. An affordance miss comes first (everything after
    it starts from the wrong place), then an unreachable target, then the rollout's own reason."""
    miss = affordance_miss(info.get("prediction"), yardstick)
    if miss is not None and miss[1] > AFFORDANCE_MISS:
        return "affordance", (f"the affordance missed by {miss[0]:.0f} px ({100 * miss[1]:.0f} cm from the expert's "
                              f"{yardstick.kind} point)")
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
