"""TCP pose targets -> joint position commands, by mink differential IK on the robot-only model.

Each control step solves one QP (FrameTask on the TCP site, a light PostureTask that keeps the elbow
in a natural configuration, joint position and velocity limits; solver daqp) from the previous joint
command and integrates the velocity over the control period; position actuators track the result.
"""

from __future__ import annotations

import mink
import numpy as np

from hulc2_app.config import IKConfig
from hulc2_app.errors import Hulc2Error
from hulc2_app.sim.scene import load_robot_model

ARM_JOINTS = tuple(f"joint{i}" for i in range(1, 8))
# A top-down ready posture: the posture task's reference and the default reset pose.
HOME_ARM_Q = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 1.9, np.pi / 4])


class IKError(Hulc2Error, RuntimeError):
    """The IK problem had no solution (it should always have one; the message says why not)."""


class IKController:
    """Differential IK for the Panda's TCP; stateless between calls apart from its scratch data."""

    def __init__(self, config: IKConfig = IKConfig()) -> None:
        self.config = config
        self.model = load_robot_model()
        self._configuration = mink.Configuration(self.model)
        self._tcp_task = mink.FrameTask(
            "tcp", "site",
            position_cost=config.position_cost,
            orientation_cost=config.orientation_cost,
            lm_damping=config.lm_damping,
        )
        self._posture_task = mink.PostureTask(self.model, cost=config.posture_cost)
        self._posture_task.set_target(self.full_q(HOME_ARM_Q, 0.04))
        self._tasks = [self._tcp_task, self._posture_task]
        self._limits = [
            mink.ConfigurationLimit(self.model),
            mink.VelocityLimit(self.model, dict(zip(ARM_JOINTS, config.max_joint_velocity, strict=True))),
        ]

    @staticmethod
    def full_q(arm_q: np.ndarray, finger: float) -> np.ndarray:
        """The robot model's 9-vector from 7 arm joints and one finger opening."""
        return np.concatenate([arm_q, [finger, finger]])

    def step(self, arm_q: np.ndarray, finger: float, target_pos: np.ndarray, target_quat: np.ndarray,
             dt: float) -> np.ndarray:
        """Arm joint command after moving towards the target TCP pose for dt seconds."""
        q = self.full_q(arm_q, finger)
        # A configuration a hair outside a limit makes the QP infeasible; keep it inside.
        q = np.clip(q, self.model.jnt_range[:, 0] + 1e-6, self.model.jnt_range[:, 1] - 1e-6)
        self._configuration.update(q)
        self._tcp_task.set_target(
            mink.SE3.from_rotation_and_translation(mink.SO3(np.asarray(target_quat)), np.asarray(target_pos))
        )
        try:
            vel = mink.solve_ik(
                self._configuration, self._tasks, dt, solver=self.config.solver,
                damping=1e-3, limits=self._limits,
            )
        except mink.NoSolutionFound as exc:  # pragma: no cover - limits are always feasible
            raise IKError(f"IK found no solution: {exc}") from exc
        self._configuration.integrate_inplace(vel, dt)
        return self._configuration.q[:7].copy()

    def solve(self, target_pos: np.ndarray, target_quat: np.ndarray, arm_q: np.ndarray = HOME_ARM_Q,
              iterations: int = 200, tolerance: float = 1e-4) -> np.ndarray:
        """Arm joints that put the TCP at the target pose (for placing the robot at reset)."""
        q = np.asarray(arm_q, dtype=float)
        for _ in range(iterations):
            q = self.step(q, 0.04, target_pos, target_quat, 0.05)
            if np.linalg.norm(self.tcp_pose(q)[0] - target_pos) < tolerance:
                break
        return q

    def tcp_pose(self, arm_q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Forward kinematics: TCP position and rotation matrix for given arm joints."""
        self._configuration.update(self.full_q(arm_q, 0.04))
        data = self._configuration.data
        site = self.model.site("tcp").id
        return data.site_xpos[site].copy(), data.site_xmat[site].reshape(3, 3).copy()

