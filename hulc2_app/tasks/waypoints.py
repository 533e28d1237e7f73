"""Turning waypoints into the relative actions a policy would emit.

A skill is a generator of Waypoints; it may look at the environment between them (where did the
block end up?). The follower moves the controller target towards each waypoint at a bounded speed,
so every step it produces is a valid rel action in [-1, 1], recorded exactly like teleop.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from hulc2_app.sim.env import PlayTableEnv
from hulc2_app.sim.rotations import mat_to_rotvec, top_down, yaw_of

# Hand yaws (heading of the TCP x axis, top-down) that keep joint 7 inside its limits. The range is
# wider than 2 pi minus a margin, so the follower turns the hand within it, never across its ends.
YAW_LOW, YAW_HIGH = -1.7, 3.1
YAW_PREFERRED = 0.7
MAX_YAW_STEP = 0.09  # rad per step


def unwrap_yaw(yaw: float) -> float:
    """The representative of a heading inside [YAW_LOW, YAW_LOW + 2 pi)."""
    return float(YAW_LOW + (yaw - YAW_LOW) % (2 * np.pi))


@dataclass
class Waypoint:
    """A TCP pose to reach (top-down at a yaw), with the gripper command to hold meanwhile."""

    pos: np.ndarray
    yaw: float
    gripper: float  # +1 open, -1 closed
    tolerance: float = 0.01  # m, measured TCP to waypoint
    speed: float = 0.6  # fraction of the largest rel step (0.04 m)
    wait: int = 0  # steps to hold after reaching (gripper motion, settling)
    max_steps: int = 60
    # The skill's approach ends once this waypoint is reached: the state in which the HULC++ agent hands
    # over to the learned policy, near the interaction and before it (tasks/handover.py).
    handover: bool = False

    def __post_init__(self) -> None:
        self.pos = np.asarray(self.pos, dtype=float)


def follow(env: PlayTableEnv, waypoints: Iterator[Waypoint]) -> Iterator[np.ndarray]:
    """Rel actions that drive the robot through the waypoints (the caller steps the env)."""
    cfg = env.config
    for wp in waypoints:
        # The env clips its target to the workspace; a waypoint beyond it (the open drawer's handle) is
        # reached where the clipped target ends, rather than chased until max_steps.
        goal = np.clip(wp.pos, *cfg.workspace)
        goal_yaw = float(np.clip(unwrap_yaw(wp.yaw), YAW_LOW, YAW_HIGH))
        stalled = 0
        last_tcp = None
        for _ in range(wp.max_steps):
            target_pos, target_rot = env.target_pose()
            tcp = env.tcp_pose()[0]
            at_target = np.linalg.norm(goal - target_pos) < 1e-3
            yaw_now = unwrap_yaw(yaw_of(target_rot))
            if yaw_now > YAW_HIGH + 0.3:  # just below YAW_LOW, wrapped around
                yaw_now -= 2 * np.pi
            # Turn towards the goal inside the allowed range, a bounded amount this step.
            yaw_next = yaw_now + float(np.clip(goal_yaw - yaw_now, -MAX_YAW_STEP, MAX_YAW_STEP))
            rot_err = mat_to_rotvec(top_down(yaw_next) @ target_rot.T)
            if at_target and abs(goal_yaw - yaw_now) < 0.02 and np.linalg.norm(rot_err) < 0.02:
                if np.linalg.norm(tcp - goal) < wp.tolerance:
                    break
                # Target reached but the arm stays away: blocked by contact or a joint limit.
                stalled = stalled + 1 if last_tcp is not None and np.linalg.norm(tcp - last_tcp) < 1e-3 else 0
                if stalled >= 5:
                    break
            last_tcp = tcp
            action = np.zeros(7)
            step = (goal - target_pos) / cfg.rel_position_scale
            norm = np.linalg.norm(step)
            if norm > wp.speed:
                step *= wp.speed / norm
            action[:3] = step
            action[3:6] = np.clip(rot_err / cfg.rel_rotation_scale, -1.0, 1.0)
            action[6] = wp.gripper
            yield action
        hold = np.zeros(7)
        hold[6] = wp.gripper
        for _ in range(wp.wait):
            yield hold
