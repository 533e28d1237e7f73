import numpy as np

from hulc2_app.config import IKConfig
from hulc2_app.sim.controller import HOME_ARM_Q, IKController
from hulc2_app.sim.rotations import mat_to_quat, mat_to_rotvec, top_down


def test_ik_reaches_top_down_poses_across_the_workspace():
    ik = IKController()
    rng = np.random.default_rng(0)
    for _ in range(25):
        pos = rng.uniform([0.25, -0.35, 0.02], [0.68, 0.35, 0.35])
        rot = top_down(rng.uniform(-1.2, 2.2))
        q = ik.solve(pos, mat_to_quat(rot))
        reached, reached_rot = ik.tcp_pose(q)
        assert np.linalg.norm(reached - pos) < 1e-3
        assert np.linalg.norm(mat_to_rotvec(rot @ reached_rot.T)) < 1e-2
        low, high = ik.model.jnt_range[:7].T
        assert np.all(q >= low) and np.all(q <= high)


def test_one_step_respects_the_joint_velocity_limits():
    config = IKConfig()
    ik = IKController(config)
    dt = 1 / 15
    far_away = np.array([0.3, 0.4, 0.05])
    q = ik.step(HOME_ARM_Q, 0.04, far_away, mat_to_quat(top_down(2.0)), dt)
    speed = np.abs(q - HOME_ARM_Q) / dt
    assert np.all(speed <= np.array(config.max_joint_velocity) + 1e-6)
    assert speed.max() > 0.5 * min(config.max_joint_velocity), "a far target should move the arm at speed"


def test_an_out_of_limit_start_is_brought_back_inside():
    ik = IKController()
    q0 = HOME_ARM_Q.copy()
    q0[3] = -3.2  # beyond joint 4's lower limit
    q = ik.step(q0, 0.04, np.array([0.45, 0.0, 0.3]), mat_to_quat(top_down(0.0)), 1 / 15)
    assert q[3] >= ik.model.jnt_range[3, 0] - 1e-9
