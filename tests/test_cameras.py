import numpy as np

from hulc2_app.sim.rotations import mat_to_euler, top_down


def test_project_deproject_round_trip(render_env):
    rng = np.random.default_rng(0)
    points = rng.uniform([0.1, -0.5, -0.05], [0.8, 0.5, 0.5], size=(500, 3))
    for cal in render_env.camera_calibrations().values():
        uvd = cal.project(points)
        back = cal.deproject(uvd[:, 0], uvd[:, 1], uvd[:, 2])
        assert np.max(np.linalg.norm(back - points, axis=1)) < 1e-6


def test_intrinsics_follow_the_pinhole_formula(render_env):
    cal = render_env.camera_calibrations()["static"]
    f = 200 / (2 * np.tan(np.deg2rad(cal.fovy_deg) / 2))
    np.testing.assert_allclose(cal.intrinsics, [[f, 0, 100], [0, f, 100], [0, 0, 1]])


def test_projected_tcp_lands_on_the_gripper_in_the_rendered_image(render_env):
    """Render the static camera and check that the pixel under the projected TCP shows the fingers."""
    env = render_env
    env.reset(seed=3)
    pose = np.zeros(7)
    for target in ([0.45, 0.05, 0.15], [0.35, -0.15, 0.25], [0.55, 0.2, 0.1]):
        pose[:3] = target
        pose[3:6] = mat_to_euler(top_down(0.3))
        pose[6] = -1.0
        for _ in range(25):
            obs, _ = env.step(pose, "abs")
        tcp = env.tcp_pose()[0]
        cal = env.camera_calibrations()["static"]
        u, v, depth = cal.project(tcp)
        row, col = int(v), int(u)
        assert 0 <= row < 200 and 0 <= col < 200
        # Within a few pixels of the projection, the depth image sees something at the TCP's depth
        # (the fingers), while the table behind it is far deeper.
        patch = obs["depth_static"][row - 2:row + 3, col - 2:col + 3]
        assert np.min(np.abs(patch - depth)) < 0.02
        table_depth = cal.project(np.array([tcp[0], tcp[1], 0.0]))[2]
        assert table_depth - depth > 0.05
        # And the colour there is the dark grey of the fingers, not the wooden table.
        pixels = obs["rgb_static"][row - 2:row + 3, col - 2:col + 3].reshape(-1, 3).astype(int)
        assert np.any(np.all(np.abs(pixels - 60) < 45, axis=1))


def test_depth_image_is_metric(render_env):
    env = render_env
    obs = env.reset(seed=1)
    cal = env.camera_calibrations()["static"]
    # A table point seen by the camera: rendered depth equals the projected depth.
    point = np.array([0.45, 0.3, 0.0])
    u, v, depth = cal.project(point)
    assert abs(obs["depth_static"][int(v), int(u)] - depth) < 0.01
