"""The HULC++ agent on the real table with the demo checkpoints: predict, approach only beyond epsilon (a second
look from above the target), then the policy; the approach's steps stay outside the step budget."""

import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from hulc2_app.agent.hulc2 import Hulc2Agent, Hulc2Config, approach_waypoints
from hulc2_app.agent.kinds import AgentKindError, agent_factory, make_agent
from hulc2_app.sim.rotations import wrap_angle, yaw_of
from hulc2_app.tasks.catalog import get_task
from hulc2_app.tasks.episode import AgentGaveUp, rollout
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
    style = prediction["style"]  # the demo run's: play's way to a block on the table, open and from above
    assert style["gripper"] == 1.0 and style["offset"][2] > 0.03 and style["similarity"] > 0.5
    np.testing.assert_allclose(target, np.array(prediction["world"]) + style["offset"], atol=1e-9)
    # the hand was handed over at the target (the waypoint's 1 cm tolerance, and a little settling)
    assert np.linalg.norm(approached[-1] - target) < 0.015


class _FirstLookAside:
    """The demo model, its first prediction moved 12 cm along the table: a first look that misses."""

    def __init__(self, predictor, shift=(0.0, 0.12, 0.0)):
        self.predictor, self.shift, self.calls = predictor, np.asarray(shift), 0

    def predict(self, rgb, text, calibration):
        prediction = self.predictor.predict(rgb, text, calibration)
        self.calls += 1
        if self.calls > 1:
            return prediction
        world = prediction.world + self.shift
        return replace(prediction, world=world, pixel=calibration.project(world)[:2])


@pytest.mark.parametrize("second_look", [True, False])
def test_the_second_look_from_above_the_target_corrects_the_descent(render_env, hulc2, second_look):
    obs = _home(render_env)
    truth = hulc2().approach.predictor.predict(obs["rgb_static"], TASK.eval[0],
                                               render_env.camera_calibrations()["static"]).world
    agent = hulc2(replace(DEFAULTS, second_look=second_look))
    agent.approach.predictor = aside = _FirstLookAside(agent.approach.predictor)
    agent.reset(TASK.eval[0], obs)
    while agent.phase == "approach":
        obs, _ = render_env.step(agent.act(obs))
    info = agent.info()
    hand = render_env.tcp_pose()[0]
    offset = np.asarray(info["prediction"]["style"]["offset"])
    if second_look:  # predicted again from above the wrong point: the hand went down to the block
        assert aside.calls == 2 and np.linalg.norm(np.array(info["first_look"]["world"]) - truth) > 0.1
        assert np.linalg.norm(np.array(info["prediction"]["world"]) - truth) < 0.02
        assert np.linalg.norm(hand - (truth + offset)) < 0.03
    else:
        assert aside.calls == 1 and info["first_look"] is None
        assert np.linalg.norm(hand - (truth + offset)) > 0.09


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


def test_approach_waypoints_rise_cross_at_the_safe_height_setting_the_gripper_first():
    tcp, target = np.array([0.4, 0.0, 0.05]), np.array([0.5, 0.2, 0.08])
    waypoints = approach_waypoints(tcp, target, yaw=0.0, grip=1.0, set_gripper_first=True)
    assert waypoints[0].max_steps == 0 and waypoints[0].wait > 0  # open in place, before moving
    points = np.array([w.pos for w in waypoints[1:]])
    np.testing.assert_allclose(points, [[0.4, 0.0, 0.08], [0.4, 0.0, SAFE_Z], [0.5, 0.2, SAFE_Z], target])
    assert all(w.gripper == 1.0 for w in waypoints) and all(w.max_steps == Hulc2Config().waypoint_steps for w in waypoints[1:])
    high = approach_waypoints(np.array([0.4, 0.0, 0.30]), target, yaw=1.5, grip=-1.0)
    (opening,) = approach_waypoints(tcp, None, yaw=0.0, grip=1.0, set_gripper_first=True)  # near: only the gripper
    np.testing.assert_allclose(opening.pos, tcp)
    np.testing.assert_allclose([w.pos for w in high], [[0.4, 0.0, 0.33], [0.5, 0.2, 0.33], target])  # one rise
    assert all(w.gripper == -1.0 and w.yaw == pytest.approx(1.5) for w in high)  # closed all the way, turned to the heading


def test_the_approach_comes_the_way_play_came_and_a_run_without_styles_the_papers_way(render_env, tmp_path):
    """The demo run's styles: to a button with the fingers closed, head-on; without approach.json the paper's
    open gripper and the hand's own heading."""
    task = get_task("turn_on_red_light")
    plain = tmp_path / "no-styles"
    shutil.copytree(AFFORDANCE, plain, ignore=shutil.ignore_patterns("approach.json"))
    for folder, closed in ((AFFORDANCE, True), (plain, False)):
        render_env.reset(scene=sample_start(task, np.random.default_rng(2)))
        obs = render_env.observe()
        agent = make_agent("approach", render_env, affordance=folder)
        agent.reset(task.eval[0], obs)
        style = agent.info()["prediction"]["style"]
        assert (style is not None) == closed
        grips = []
        while agent.phase == "approach":
            try:
                obs, _ = render_env.step(agent.act(obs))
            except AgentGaveUp:
                break
            grips.append(obs["robot_obs"][-1])
        assert grips and all((g < 0) == closed for g in grips[-5:])
        if closed:
            assert style["yaw"] is not None and abs(wrap_angle(yaw_of(render_env.tcp_pose()[1]) - style["yaw"])) < 0.1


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


def test_a_new_agent_kind_is_one_registry_entry(monkeypatch):
    # everything that lists, builds or judges agents reads the registry: a kind added there runs in the benchmark
    # and is named in the commands' help, nothing else touched
    from hulc2_app.agent.kinds import AGENT_KINDS, AgentKind, kinds_help
    from hulc2_app.evaluate.benchmark import BenchmarkSpec, run_benchmark

    class Still:
        phase = "still"

        def reset(self, instruction, obs, task=None):
            pass

        def act(self, obs):
            return np.r_[np.zeros(6), 1.0]

        def info(self):
            return {}

    monkeypatch.setitem(AGENT_KINDS, "still", AgentKind("still", "holds still", (), lambda env, seed, loaded: Still()))
    assert "still: holds still" in kinds_help()
    summary = run_benchmark(BenchmarkSpec("still", seed=1, max_steps=3), chains=1)
    (run,) = summary["results"][0]["runs"]
    assert summary["agent"] == "still" and (run["steps"], run["reason"], run["cause"]) == (3, "budget", "budget")
