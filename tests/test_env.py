import numpy as np
import pytest

from hulc2_app.sim import layout
from hulc2_app.sim.env import ROBOT_OBS_NAMES, SCENE_OBS_NAMES, ActionError


def test_observation_layout(render_env):
    obs = render_env.reset(seed=0)
    assert obs["rgb_static"].shape == (200, 200, 3) and obs["rgb_static"].dtype == np.uint8
    assert obs["depth_static"].shape == (200, 200)
    assert obs["rgb_gripper"].shape == (84, 84, 3)
    assert obs["depth_gripper"].shape == (84, 84)
    assert obs["robot_obs"].shape == (len(ROBOT_OBS_NAMES),) == (15,)
    assert obs["scene_obs"].shape == (len(SCENE_OBS_NAMES),)


def test_steps_without_images_skip_the_cameras_and_then_render_again(render_env):
    render_env.reset(seed=0)
    with render_env.without_images():
        obs, _ = render_env.step(np.array([0.2, 0, 0, 0, 0, 0, 1.0]))
        assert "rgb_static" not in obs and obs["robot_obs"].shape == (15,)
    assert render_env.step(np.zeros(7) + [0, 0, 0, 0, 0, 0, 1])[0]["rgb_gripper"].shape == (84, 84, 3)


def test_restored_state_renders_bit_identically(render_env):
    env = render_env
    env.reset(seed=5)
    rng = np.random.default_rng(0)
    for _ in range(20):
        env.step(np.append(rng.uniform(-1, 1, 6), rng.choice([-1.0, 1.0])))
    state = env.get_state()
    first = env.observe()
    for _ in range(15):
        env.step(np.append(rng.uniform(-1, 1, 6), 1.0))
    env.set_state(state)
    again = env.observe()
    for key in ("rgb_static", "depth_static", "rgb_gripper", "depth_gripper", "robot_obs", "scene_obs"):
        np.testing.assert_array_equal(first[key], again[key])
    # ...and the future is the same too: stepping from a restored state is deterministic.
    action = np.array([0.3, -0.2, 0.1, 0.0, 0.0, 0.2, -1.0])
    a = env.step(action)[0]["scene_obs"]
    env.set_state(state)
    b = env.step(action)[0]["scene_obs"]
    np.testing.assert_array_equal(a, b)


def test_state_from_another_scene_version_is_rejected(physics_env):
    with pytest.raises(ValueError, match="different scene version"):
        physics_env.set_state(np.zeros(10))


@pytest.mark.parametrize("bad", [np.zeros(6), np.zeros((7, 1)), [0, 0, np.nan, 0, 0, 0, 1], [np.inf] * 7])
def test_bad_actions_raise_clear_errors(physics_env, bad):
    physics_env.reset(seed=0)
    before = physics_env.get_state()
    with pytest.raises(ActionError):
        physics_env.step(np.asarray(bad, dtype=float))
    np.testing.assert_array_equal(before, physics_env.get_state())


def test_unknown_action_kind(physics_env):
    with pytest.raises(ActionError, match="kind"):
        physics_env.step(np.zeros(7), "velocity")


def test_rel_action_moves_the_tcp_target_by_the_calvin_scale(physics_env):
    env = physics_env
    env.reset(seed=0)
    start = env.target_pose()[0]
    env.step(np.array([0.5, -0.25, 1.0, 0, 0, 0, 1.0]))
    np.testing.assert_allclose(env.target_pose()[0] - start, [0.02, -0.01, 0.04], atol=1e-9)
    for _ in range(10):
        env.step(np.array([0, 0, 0, 0, 0, 0, 1.0]))
    np.testing.assert_allclose(env.tcp_pose()[0], env.target_pose()[0], atol=3e-3)


def test_abs_action_reaches_the_pose(physics_env):
    env = physics_env
    env.reset(seed=0)
    goal = np.array([0.5, 0.1, 0.12, np.pi, 0.0, 0.4, 1.0])
    for _ in range(30):
        _, info = env.step(goal, "abs")
    assert not info.target_clipped
    pos, rot = env.tcp_pose()
    np.testing.assert_allclose(pos, goal[:3], atol=3e-3)
    assert np.degrees(abs(np.arctan2(rot[1, 0], rot[0, 0]) - 0.4)) < 1.5


def test_target_outside_the_workspace_is_clipped_and_reported(physics_env):
    env = physics_env
    env.reset(seed=0)
    _, info = env.step(np.array([2.0, 0.0, -1.0, 0, 0, 0, 1.0]), "abs")
    assert info.target_clipped
    low, high = env.config.workspace
    target = env.target_pose()[0]
    assert np.all(target >= low - 1e-12) and np.all(target <= high + 1e-12)
    _, info = env.step(np.array([3.0, 0, 0, 0, 0, 0, 1.0]))
    assert info.action_clipped


def test_pressing_a_button_toggles_its_light_once(physics_env):
    env = physics_env
    env.reset(scene=layout.sample_layout(np.random.default_rng(0), lights=dict.fromkeys(layout.LIGHTS, False)))
    x, y = layout.BUTTONS["green"]
    toggles = []

    def go(z, n):
        for _ in range(n):
            toggles.extend(env.step(np.array([x, y, z, np.pi, 0, 0, -1.0]), "abs")[1].toggled)

    go(0.1, 25)
    go(layout.BUTTON_TOP_Z - 0.008, 15)  # fingertips 1.8 cm into the button's travel
    go(0.1, 15)
    assert toggles == ["green"]
    assert env.lights() == {"red": False, "green": True, "blue": False}
    assert env.scene_obs()[SCENE_OBS_NAMES.index("light_green")] == 1.0
