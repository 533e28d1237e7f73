"""The HULC++ agent (the HULC++ paper, Mees et al. 2022): the affordance model says where, a model-based
controller takes the hand there, the learned HULC policy does the interaction.

Per instruction: predict the affordance on the static image, aim at the predicted 3D point plus an
approach offset, and move there with top-down waypoints through a safe height (tasks/waypoints.py follow)
only if the predicted pixel is more than epsilon pixels from the projected TCP; from above the target,
predict again and descend to the new point if it moved (a second look, which the paper does not take); then
hand over to the policy with the same instruction. The paper opens the gripper first; we set it the way play
came to such an interaction, and turn the hand to play's heading where play's is the same every time (the affordance
run's approach style, affordance/approach_style.py: closed to press or push, open to grasp; a held block
stays held). A run without styles approaches the paper's way.
The approach's steps report phase "approach", which the rollout does not count against the step budget
(tasks/episode.py).

make_agent builds any agent behind the rollout API by kind: hulc2 (the above), hulc (the policy alone),
expert (the scripted skills, the ceiling) and approach (the model-based approach only: what the policy adds).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Protocol

import numpy as np

from hulc2_app.errors import Hulc2Error
from hulc2_app.sim.env import ROBOT_OBS_NAMES, PlayTableEnv
from hulc2_app.sim.observation import Observation
from hulc2_app.sim.rotations import yaw_of
from hulc2_app.tasks.catalog import Task
from hulc2_app.tasks.episode import APPROACH, Agent, AgentGaveUp
from hulc2_app.tasks.skills import SAFE_Z
from hulc2_app.tasks.waypoints import YAW_HIGH, YAW_LOW, Waypoint, follow, unwrap_yaw

if TYPE_CHECKING:  # the predictor's module needs torch, which only the learned kinds load
    from hulc2_app.affordance.predict import Prediction
    from hulc2_app.sim.cameras import CameraCalibration

POLICY, DONE = "policy", "done"
OPEN, CLOSED = 1.0, -1.0
_GRIPPER_WIDTH, _GRIPPER_ACTION = ROBOT_OBS_NAMES.index("gripper_width"), ROBOT_OBS_NAMES.index("gripper_action")


class Predictor(Protocol):
    """The affordance model as the agent uses it (affordance/predict.py AffordancePredictor)."""

    def predict(self, rgb_static: np.ndarray, text: str, calibration: CameraCalibration) -> Prediction:
        ...


@dataclass(frozen=True)
class Hulc2Config:
    """Every constant of HULC++ control; the paper's simulation values, mapped onto our table's axes."""

    epsilon_px: float = 15.0  # approach only if the predicted pixel is farther than this from the projected TCP
    # m, added to the predicted point. The paper's sim offset is [0, -0.025, 0.05]; our policy learnt to finish
    # from our skills' handover states, which lie 5 cm straight above the predicted point (median over the 43
    # tasks: [0.001, -0.003, 0.052]); 5 cm up lands 2.3 cm from them, the paper's 2.5 cm aside 3.3-3.5 cm
    offset: tuple[float, float, float] = (0.0, 0.0, 0.05)
    # m: a closed hand this wide holds something (a block: 3.6 cm; closed on nothing: 0); the paper's agent
    # opens a closed gripper first, which would drop the block a place or stack instruction is about
    holding_width: float = 0.01
    rise: float = 0.03  # m, straight up first, clear of whatever the hand touches
    safe_z: float = SAFE_Z  # transit height across the table (the skills' own)
    tolerance: float = 0.01  # m: a waypoint is reached within this (else it stalls or runs out of steps)
    waypoint_steps: int = 200  # most steps one waypoint is tracked
    speed: float = 0.6  # fraction of the largest rel step
    open_steps: int = 7  # steps holding still with the gripper opening, when it was closed
    # predict again from above the first target, at the transit height, and aim the descent at the new point
    # when it moved more than second_look_m: the object in view with the hand near it, as in play's labelled
    # frames (docs/experiments.md "A second look")
    second_look: bool = True
    second_look_m: float = 0.01


@dataclass(frozen=True)
class Target:
    """The affordance prediction for one instruction and where the approach aims."""

    pixel: np.ndarray  # (u, v) in the 200x200 static image
    depth: float
    sigma: float
    world: np.ndarray  # the deprojected 3D point
    target: np.ndarray  # world + offset, inside the workspace
    tcp_pixel: np.ndarray  # the projected TCP at the start
    distance_px: float  # predicted pixel to projected TCP
    style: dict | None = None  # how the hand comes (affordance/approach_style.py), None: the paper's way

    def to_dict(self) -> dict:
        return {"pixel": self.pixel.tolist(), "depth": self.depth, "sigma": self.sigma, "world": self.world.tolist(),
                "target": self.target.tolist(), "tcp_pixel": self.tcp_pixel.tolist(), "distance_px": self.distance_px,
                "style": self.style}


def approach_waypoints(tcp: np.ndarray, target: np.ndarray | None, yaw: float, grip: float,
                       config: Hulc2Config = Hulc2Config(), set_gripper_first: bool = False) -> list[Waypoint]:
    """Top-down waypoints holding the gripper command `grip`: (the gripper set to it in place,) up, up to the
    safe height, across above the target, down to it, turning to `yaw` on the way; consecutive duplicates (a
    hand already high) dropped. target None (the hand is near enough): no motion, only the gripper set."""
    yaw = float(np.clip(unwrap_yaw(yaw), YAW_LOW, YAW_HIGH))
    tcp = np.asarray(tcp, float)
    waypoints = [Waypoint(tcp, yaw, grip, max_steps=0, wait=config.open_steps)] if set_gripper_first else []
    if target is None:
        return waypoints
    target = np.asarray(target, float)
    transit = max(config.safe_z, tcp[2] + config.rise, target[2])
    last = tcp
    for point in map(np.asarray, ([*tcp[:2], tcp[2] + config.rise], [*tcp[:2], transit], [*target[:2], transit])):
        if np.linalg.norm(point - last) >= config.tolerance:
            waypoints.append(Waypoint(point, yaw, grip, config.tolerance, config.speed, max_steps=config.waypoint_steps))
            last = point
    waypoints.append(Waypoint(target, yaw, grip, config.tolerance, config.speed, max_steps=config.waypoint_steps))
    return waypoints


class ModelBasedApproach:
    """Predict, then (beyond epsilon) the waypoint approach to the target with a second look from above it; the
    shared part of hulc2 and approach. Reads the live env for the TCP, the controller target and the static
    camera's calibration."""

    def __init__(self, env: PlayTableEnv, predictor: Predictor, config: Hulc2Config = Hulc2Config()) -> None:
        self.env, self.predictor, self.config = env, predictor, config
        self.target: Target | None = None
        self.prediction: Prediction | None = None  # the model's full output (the heatmap), for display
        self.first: Target | None = None  # the first look's target, when the second look moved the aim
        self.steps = 0
        self.left: float | None = None  # m, the hand to its target once the approach is over (None: none ran)
        self._moving = False
        self._actions: Iterator[np.ndarray] = iter(())

    def _predict(self, instruction: str, image: np.ndarray | None) -> tuple[Prediction, Target]:
        """The prediction on the static image (rendered now when None) and where it aims."""
        if image is None:  # the step before ran without images (a headless approach): render this state
            image = self.env.observe().get("rgb_static")
        if image is None:
            raise Hulc2Error("the HULC++ agent needs the static camera's image; this environment does not render")
        calibration = self.env.camera_calibrations()["static"]
        prediction = self.predictor.predict(image, instruction, calibration)
        tcp_pixel = calibration.project(self.env.tcp_pose()[0])[:2]
        style = getattr(prediction, "style", None)
        offset = style.offset if style is not None and style.offset is not None else self.config.offset
        target = np.clip(prediction.world + np.asarray(offset), *self.env.config.workspace)
        distance = float(np.linalg.norm(prediction.pixel - tcp_pixel))
        return prediction, Target(prediction.pixel, prediction.depth, prediction.sigma, prediction.world, target,
                                  tcp_pixel, distance, style.to_dict() if style is not None else None)

    def plan(self, instruction: str, obs: Observation) -> bool:
        """Predict the affordance on obs and plan the approach; True when there is one to follow."""
        self.prediction, self.target = self._predict(instruction, obs.get("rgb_static"))
        self.first = None
        style = getattr(self.prediction, "style", None)
        target, distance, tcp = self.target.target, self.target.distance_px, self.env.tcp_pose()[0]
        self.steps, self.left = 0, None
        shut = obs["robot_obs"][_GRIPPER_ACTION] < 0  # the gripper action in effect: -1 closed
        holding = shut and obs["robot_obs"][_GRIPPER_WIDTH] >= self.config.holding_width
        # a held block stays held; else play's gripper command for such an interaction (the paper's: open)
        grip = CLOSED if holding else (style.gripper if style is not None else OPEN)
        yaw = style.yaw if style is not None and style.yaw is not None else yaw_of(self.env.target_pose()[1])
        change = shut != (grip < 0)
        moving = self._moving = distance > self.config.epsilon_px
        if not moving and not change:
            self._actions = iter(())
            return False
        waypoints = approach_waypoints(tcp, target if moving else None, yaw, grip, self.config, change)
        if moving and self.config.second_look:
            self._actions = self._with_second_look(instruction, waypoints)
        else:
            self._actions = follow(self.env, iter(waypoints))
        return True

    def _with_second_look(self, instruction: str, waypoints: list[Waypoint]) -> Iterator[np.ndarray]:
        """Follow the waypoints to above the target, predict again there and, when the point moved more than
        second_look_m, go across at this height above the new one and descend to it."""
        *above, down = waypoints
        yield from follow(self.env, iter(above))
        prediction, second = self._predict(instruction, None)
        if np.linalg.norm(second.world - self.target.world) <= self.config.second_look_m:
            yield from follow(self.env, iter([down]))  # the first look stays the one shown and aimed at
            return
        self.first, self.prediction, self.target = self.target, prediction, second
        height = max(self.env.tcp_pose()[0][2], second.target[2])
        across = replace(down, pos=np.array([*second.target[:2], height]))
        yield from follow(self.env, iter([across, replace(down, pos=second.target)]))

    def next_action(self) -> np.ndarray | None:
        """The approach's next rel action, None once it is over."""
        action = next(self._actions, None)
        if action is not None:
            self.steps += 1
        elif self._moving and self.left is None:
            self.left = float(np.linalg.norm(self.env.tcp_pose()[0] - self.target.target))
        return action


class Hulc2Agent:
    """HULC++: the model-based approach (phase "approach"), then the learned policy (phase "policy")."""

    def __init__(self, env: PlayTableEnv, predictor: Predictor, policy: Agent, config: Hulc2Config = Hulc2Config()) -> None:
        self.approach = ModelBasedApproach(env, predictor, config)
        self.policy = policy
        self.phase = POLICY
        self._instruction = ""
        self._policy_steps = 0

    def reset(self, instruction: str, obs: Observation, task: Task | None = None) -> None:
        """Predict where to go and plan the approach; the task is not read (the words alone)."""
        self._instruction, self._policy_steps = instruction, 0
        self.phase = APPROACH if self.approach.plan(instruction, obs) else POLICY
        if self.phase == POLICY:
            self.policy.reset(instruction, obs)

    def act(self, obs: Observation) -> np.ndarray:
        if self.phase == APPROACH:
            action = self.approach.next_action()
            if action is not None:
                return action
            self.phase = POLICY  # hand over: the policy starts from the state the approach left
            if "rgb_static" not in obs:  # the approach ran without images (headless): the policy needs them
                obs = self.approach.env.observe()
            self.policy.reset(self._instruction, obs)
        self._policy_steps += 1
        return self.policy.act(obs)

    def info(self) -> dict:
        target = self.approach.target
        return {"phase": self.phase, "prediction": target.to_dict() if target else None,
                "steps": {APPROACH: self.approach.steps, POLICY: self._policy_steps}, "approach_left_m": self.approach.left,
                "first_look": self.approach.first.to_dict() if self.approach.first else None}


class ApproachAgent:
    """The model-based approach alone, then it gives up: how far prediction and controller get by themselves."""

    def __init__(self, env: PlayTableEnv, predictor: Predictor, config: Hulc2Config = Hulc2Config()) -> None:
        self.approach = ModelBasedApproach(env, predictor, config)
        self.phase = DONE

    def reset(self, instruction: str, obs: Observation, task: Task | None = None) -> None:
        self.phase = APPROACH if self.approach.plan(instruction, obs) else DONE

    def act(self, obs: Observation) -> np.ndarray:
        action = self.approach.next_action() if self.phase == APPROACH else None
        if action is None:
            self.phase = DONE
            raise AgentGaveUp("the model-based approach ended; this agent has no learned policy to go on")
        return action

    def info(self) -> dict:
        target = self.approach.target
        return {"phase": self.phase, "prediction": target.to_dict() if target else None,
                "steps": {APPROACH: self.approach.steps}, "approach_left_m": self.approach.left}
