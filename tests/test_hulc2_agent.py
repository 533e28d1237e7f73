"""The HULC++ agent on the real table with the demo checkpoints: predict once, approach only beyond epsilon,
then the policy; the approach's steps stay outside the step budget."""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from hulc2_app.agent.hulc2 import AgentKindError, Hulc2Agent, Hulc2Config, agent_factory, approach_waypoints, make_agent
from hulc2_app.agent.rollout import rollout
from hulc2_app.tasks.catalog import get_task
from hulc2_app.tasks.skills import SAFE_Z
from hulc2_app.tasks.start_states import sample_start
from hulc2_app.tasks.symbolic import snapshot

MODELS = Path(__file__).parents[1] / "models"
AFFORDANCE, POLICY = MODELS / "demo-affordance", MODELS / "demo-policy"
TASK = get_task("lift_red_block_table")
DEFAULTS = Hulc2Config()


@pytest.fixture(scope="module")
def hulc2(render_env):
    """A seeded hulc2 agent maker on the rendering env, the checkpoints loaded once."""
    loaded = agent_factory("hulc2", AFFORDANCE, POLICY)(render_env, 0)
    return lambda config=DEFAULTS: Hulc2Agent(render_env, loaded.approach.predictor, loaded.policy, config)


def _home(env, seed=0):
    env.reset(scene=sample_start(TASK, np.random.default_rng(seed)))
    return env.observe()


def test_a_hulc2_rollout_approaches_then_hands_over_and_the_approach_is_not_budgeted(render_env, hulc2):
    _home(render_env)
    agent, phases, approached = hulc2(), [], []

    def on_step(*_):
        phases.append(agent.phase)
        if agent.phase == "approach":
            approached.append(render_env.tcp_pose()[0])

    result = rollout(render_env, agent, TASK, TASK.eval[0], max_steps=3, on_step=on_step)
    info = agent.info()
    approach = info["steps"]["approach"]
    assert approach > 0 and phases == ["approach"] * approach + ["policy"] * 3
    assert (result.steps, result.approach_steps, result.reason) == (3, approach, "budget")
    assert info["steps"]["policy"] == 3 and info["phase"] == result.phase == "policy"
    prediction = info["prediction"]
    assert prediction["distance_px"] > DEFAULTS.epsilon_px  # home is far from the red block
    target = np.array(prediction["target"])
    np.testing.assert_allclose(target, np.array(prediction["world"]) + DEFAULTS.offset, atol=1e-9)
    # the hand was handed over at the target (the waypoint's 1 cm tolerance, and a little settling)
    assert np.linalg.norm(approached[-1] - target) < 0.015


def test_the_switch_rule_skips_the_approach_when_the_tcp_is_near_the_predicted_pixel(render_env, hulc2):
    obs = _home(render_env)
    far = hulc2()
    far.reset(TASK.eval[0], obs)
    distance = far.info()["prediction"]["distance_px"]
    # the same prediction, an epsilon just either side of it: the rule, not the numbers, decides
    near = hulc2(replace(DEFAULTS, epsilon_px=distance + 0.5))
    near.reset(TASK.eval[0], obs)
    assert (far.phase, near.phase) == ("approach", "policy")
    near.act(obs)
    assert near.info()["steps"] == {"approach": 0, "policy": 1}


def test_the_approach_agent_stops_after_the_approach_with_no_budgeted_step(render_env):
    _home(render_env)
    agent = make_agent("approach", render_env, affordance=AFFORDANCE)
    result = rollout(render_env, agent, TASK, TASK.eval[0], max_steps=5)
    assert (result.steps, result.reason, result.phase) == (0, "gave_up", "done")
    assert result.approach_steps == agent.info()["steps"]["approach"] > 0
    assert "model-based approach ended" in result.error


def test_approach_waypoints_rise_cross_at_the_safe_height_and_open_a_closed_gripper_first():
    tcp, target = np.array([0.4, 0.0, 0.05]), np.array([0.5, 0.2, 0.08])
    waypoints = approach_waypoints(tcp, target, yaw=0.0, gripper_closed=True)
    assert waypoints[0].max_steps == 0 and waypoints[0].wait > 0  # open in place, before moving
    points = np.array([w.pos for w in waypoints[1:]])
    np.testing.assert_allclose(points, [[0.4, 0.0, 0.08], [0.4, 0.0, SAFE_Z], [0.5, 0.2, SAFE_Z], target])
    assert all(w.gripper == 1.0 and w.tolerance == 0.01 and w.max_steps == 200 for w in waypoints[1:])
    high = approach_waypoints(np.array([0.4, 0.0, 0.30]), target, yaw=0.0, gripper_closed=False)
    (opening,) = approach_waypoints(tcp, None, yaw=0.0, gripper_closed=True)  # near enough: only open the hand
    np.testing.assert_allclose(opening.pos, tcp)
    np.testing.assert_allclose([w.pos for w in high], [[0.4, 0.0, 0.33], [0.5, 0.2, 0.33], target])  # one rise


def test_a_held_block_stays_held_through_the_approach(render_env, hulc2):
    """A place instruction starts with the block in the hand: the agent must not open it on the way."""
    env, task = render_env, get_task("place_in_slider")
    env.reset(scene=sample_start(task, np.random.default_rng(1)))
    obs = env.observe()
    assert obs["robot_obs"][-1] < 0 and obs["robot_obs"][6] > DEFAULTS.holding_width  # closed on the block
    agent = hulc2()
    agent.reset(task.eval[0], obs)
    assert agent.phase == "approach"
    while agent.phase == "approach":
        obs, _ = env.step(agent.act(obs))
        assert obs["robot_obs"][-1] < 0, "the hand opened during the approach"
    assert snapshot(env).held() is not None, "the block was dropped"


def test_agents_are_refused_clearly(render_env, tmp_path):
    with pytest.raises(AgentKindError, match="unknown agent 'hulc3'; choose one of hulc2, hulc, expert, approach"):
        make_agent("hulc3", render_env)
    with pytest.raises(AgentKindError, match="needs a trained affordance checkpoint"):
        make_agent("hulc2", render_env, policy=POLICY)
    with pytest.raises(AgentKindError, match="the policy checkpoint .*gone does not exist"):
        make_agent("hulc", render_env, policy=tmp_path / "gone")
    assert make_agent("expert", render_env).phase == "scripted"
