"""Why a subtask failed, in the terms a researcher debugs HULC++ in: the affordance model pointed elsewhere,
the model-based controller could not reach its target, or the learned policy ran out of steps.

The yardstick for the affordance is what a label would have said for this start state: the scripted
skill is run from it (physics only, the state restored afterwards) and the interaction it is about is
found exactly as the labels find one in play (annotate/labels.py: a grasp, a press or a release, the
window's own). The model's predicted point is compared with that interaction's point. A release (placing,
stacking) is judged by what it does instead: play lets go anywhere on the shelf or on any other block, so a
point centimetres from the expert's own release can be as good as it; the held block is carried to the
predicted point by the scripted controller and let go there, and the oracle says whether the task is done.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from hulc2_app.annotate.labels import find_interactions, window_interaction
from hulc2_app.errors import Hulc2Error
from hulc2_app.sim.env import PlayTableEnv
from hulc2_app.sim.observation import Frame
from hulc2_app.tasks import skills
from hulc2_app.tasks.catalog import Task
from hulc2_app.tasks.handover import REACHED
from hulc2_app.tasks.oracle import task_done
from hulc2_app.tasks.symbolic import snapshot
from hulc2_app.tasks.waypoints import follow

# m: a predicted point this far from the expert's interaction point is a miss (the labels the model learnt
# from lie within about a centimetre of it; the policy finishes from a few centimetres off, not more)
AFFORDANCE_MISS = 0.04
MAX_EXPERT_STEPS = 600  # the longest skill (a held block set down first, then across the table) takes ~300
SETTLE_STEPS = 30  # after a release and the rise: a dropped block comes to rest (2 s at 15 Hz)
CAUSES = ("affordance", "unreachable", "budget", "gave_up", "error", "stopped")


@dataclass(frozen=True)
class Yardstick:
    """Where the scripted expert interacts for a task from a start state, in the world and the static image."""

    point: np.ndarray  # (3,) the TCP at the interaction
    pixel: np.ndarray  # (u, v) of it in the 200x200 static image
    kind: str  # grasp, press or release
    yaw: float  # the hand's heading at the interaction
    state: np.ndarray  # the start state it was found from (env.get_state())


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
    return Yardstick(interaction.point, pixel, interaction.kind, float(interaction.yaw), state)


def release_lands(env: PlayTableEnv, task: Task, yardstick: Yardstick, point: np.ndarray) -> bool | None:
    """Whether letting the held block go at `point` from the yardstick's start state does the task: the block
    is carried there at the expert's heading (skills.release_at), let go, and the oracle asked every step as
    in a rollout. None where no block is held. Physics only; the env is put back as it was."""
    now = env.get_state()
    try:
        env.set_state(yardstick.state)
        with env.without_images():
            start = snapshot(env)
            hold = np.zeros(7)
            hold[6] = skills.OPEN
            release = follow(env, skills.release_at(env, np.asarray(point, dtype=float), yardstick.yaw))
            for step, action in enumerate(itertools.chain(release, itertools.repeat(hold, SETTLE_STEPS))):
                if step >= MAX_EXPERT_STEPS:
                    return False
                env.step(action)
                if task_done(task, start, snapshot(env)):
                    return True
            return False
    except skills.SkillError:
        return None
    finally:
        env.set_state(now)


def affordance_miss(prediction: dict | None, yardstick: Yardstick | None) -> tuple[float, float] | None:
    """(pixels, metres) from the predicted point to the expert's interaction point; None without either."""
    if prediction is None or yardstick is None:
        return None
    return (float(np.linalg.norm(np.asarray(prediction["pixel"]) - yardstick.pixel)),
            float(np.linalg.norm(np.asarray(prediction["world"]) - yardstick.point)))


def affordance_hit(env: PlayTableEnv, task: Task, yardstick: Yardstick, point: np.ndarray) -> bool | None:
    """Whether a predicted point serves the task from the yardstick's state: a release lands there
    (release_lands), any other interaction lies within AFFORDANCE_MISS of the expert's point."""
    if yardstick.kind == "release":
        return release_lands(env, task, yardstick, point)
    return bool(np.linalg.norm(np.asarray(point) - yardstick.point) <= AFFORDANCE_MISS)


def diagnose(reason: str | None, error: str | None, max_steps: int, info: dict, yardstick: Yardstick | None,
             lands: bool | None = None) -> tuple[str, str]:
    """(cause, a sentence) for a failed subtask: the agent's report (info(): its prediction and how far its
    approach ended from the target) against the expert's interaction; `lands`: whether a release at the
    prediction does the task (release_lands; None: judge by the distance). An affordance miss comes first
    (everything after it starts from the wrong place), then an unreachable target, then the rollout's reason."""
    miss = affordance_miss(info.get("prediction"), yardstick)
    if miss is not None and lands is False:
        return "affordance", (f"letting go at the predicted point would not do the task ({100 * miss[1]:.0f} cm "
                              f"from the expert's release)")
    if miss is not None and lands is None and miss[1] > AFFORDANCE_MISS:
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
