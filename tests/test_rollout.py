"""Rollouts judge every step: they stop at the oracle's first success, at the budget, or when the agent quits."""

import numpy as np
import pytest
from helpers import wait_for

from hulc2_app.tasks.catalog import CATALOG, get_task
from hulc2_app.tasks.chains import choose_task, run_chain, sample_chains
from hulc2_app.tasks.episode import AgentGaveUp, rollout
from hulc2_app.tasks.expert import ExpertAgent, run_task
from hulc2_app.tasks.oracle import task_done
from hulc2_app.tasks.skills import SKILLS, SkillError, for_task
from hulc2_app.tasks.start_states import sample_start
from hulc2_app.tasks.symbolic import apply_effects, snapshot, symbolic
from hulc2_app.ui.sim_loop import SimLoop


class Replay:
    """Plays back a list of actions, then holds still; remembers what it was told."""

    phase = "replay"

    def __init__(self, actions=(), give_up_after=None):
        self.actions, self.give_up_after = list(actions), give_up_after
        self.instructions, self.calls = [], 0

    def reset(self, instruction, obs, task=None):
        self.instructions.append(instruction)
        self.calls = 0

    def act(self, obs):
        if self.give_up_after is not None and self.calls >= self.give_up_after:
            raise AgentGaveUp("nothing left to try")
        self.calls += 1
        if self.calls <= len(self.actions):
            return self.actions[self.calls - 1]
        hold = np.zeros(7)
        hold[6] = obs["robot_obs"][-1]  # the gripper action it already has
        return hold

    def info(self):
        return {"calls": self.calls}


def _start(env, name, seed=0):
    task = get_task(name)
    scene = sample_start(task, np.random.default_rng(seed))
    env.reset(scene=scene)
    return task, scene


def test_the_rollout_stops_at_the_first_step_the_oracle_says_done(physics_env):
    task, scene = _start(physics_env, "open_drawer")
    # Find that step by hand: the expert's actions, the oracle asked after each.
    expert, start, actions, first_done = ExpertAgent(physics_env), snapshot(physics_env), [], None
    expert.reset("", physics_env.observe(), task)
    while first_done is None:
        actions.append(expert.act(None))
        physics_env.step(actions[-1])
        if task_done(task, start, snapshot(physics_env)):
            first_done = len(actions)
    actions += [expert.act(None) for _ in range(10)]  # more than it will be asked for
    physics_env.reset(scene=scene)
    agent = Replay(actions)
    steps = []
    result = rollout(physics_env, agent, task, "open the drawer", 240, on_step=lambda *a: steps.append(a))
    assert (result.success, result.steps, result.reason) == (True, first_done, None)
    assert agent.calls == first_done == len(steps) and agent.instructions == ["open the drawer"]
    assert result.phase == "replay" and result.task == "open_drawer"


def test_an_agent_that_never_succeeds_stops_at_the_budget_or_when_it_gives_up(physics_env):
    task, _ = _start(physics_env, "lift_red_block_table")
    result = rollout(physics_env, Replay(), task, "lift the red block", 12)
    assert (result.success, result.steps, result.reason) == (False, 12, "budget")
    result = rollout(physics_env, Replay(give_up_after=3), task, "lift the red block", 12)
    assert (result.success, result.steps, result.reason, result.error) == (False, 3, "gave_up", "nothing left to try")


def test_skill_errors_and_invalid_actions_end_the_rollout_with_their_message(physics_env):
    task, _ = _start(physics_env, "open_drawer")
    before = physics_env.get_state()
    result = rollout(physics_env, Replay([np.full(7, np.nan)]), task, "open the drawer", 10)
    assert (result.reason, result.steps) == ("error", 0) and "NaN" in result.error
    assert np.array_equal(physics_env.get_state(), before), "the invalid action changed nothing"
    result = rollout(physics_env, ExpertAgent(physics_env), get_task("place_in_container"), "place it", 10)
    assert (result.success, result.reason, result.phase) == (False, "error", "scripted")
    assert "block in the gripper" in result.error


def test_chains_stop_at_the_first_failure_with_any_agent(physics_env):
    chain = sample_chains(1, seed=5)[0]
    idle = Replay()
    result = run_chain(physics_env, chain, idle, max_steps=5)
    assert result.completed == 0 and [r.reason for r in result.runs] == ["budget"]
    assert idle.instructions == [get_task(chain.tasks[0]).train[0]]

    class FirstOnly(ExpertAgent):
        """The expert for the first subtask; it gives up on the next (the instruction is what it sees)."""

        def reset(self, instruction, obs, task=None):
            self.told = [*getattr(self, "told", []), instruction]
            super().reset(instruction, obs, task if len(self.told) == 1 else None)

    agent = FirstOnly(physics_env)
    result = run_chain(physics_env, chain, agent, held_out=True)
    assert result.completed == 1 and len(result.runs) == 2 and result.runs[1].reason == "error"
    assert agent.told == [get_task(n).eval[0] for n in chain.tasks[:2]]


def test_every_task_kind_has_one_registered_skill_and_a_light_is_not_pressed_twice(physics_env):
    assert set(SKILLS) == {t.kind for t in CATALOG}
    _start(physics_env, "turn_off_red_light")  # the red light is on
    with pytest.raises(SkillError, match="red light is already on"):
        next(for_task(get_task("turn_on_red_light"), physics_env))


def test_the_category_sampler_leaves_out_the_categories_it_is_told(physics_env):
    _start(physics_env, "lift_red_block_table")
    state = symbolic(snapshot(physics_env))
    rng = np.random.default_rng(0)
    drawn = {choose_task(rng, state, {"lift", "light"}).category for _ in range(200)}
    assert drawn and not drawn & {"lift", "light"}
    assert choose_task(rng, state, {t.category for t in CATALOG}) is None


def test_the_sim_loop_runs_an_agent_then_hands_back_to_teleop(physics_env):
    task, _ = _start(physics_env, "turn_on_red_light", seed=2)
    loop = SimLoop(physics_env)
    done = []
    loop.start()
    try:
        assert loop.source_name == "teleop"
        loop.run_agent(ExpertAgent(physics_env), task, task.train[0], 240, done.append).result(5)
        assert loop.source_name == "agent"
        result = wait_for(lambda: done and done[0], timeout=20, what="the agent's rollout")
        assert result.success and result.reason is None and loop.source_name == "teleop"
        assert loop.call(lambda env: env.lights()["red"])
        target = loop.call(lambda env: env.target_pose()[0])
        assert np.linalg.norm(loop.goal_pos - target) < 1e-9, "teleop goes on from where the agent left"

        # Moving the gizmo while an agent acts stops it at once; the goal stays where the arm is.
        drawer = get_task("open_drawer")
        loop.run_agent(ExpertAgent(physics_env), drawer, drawer.train[0], 240, done.append).result(5)
        began = loop.steps
        wait_for(lambda: loop.steps >= began + 5, what="five agent steps")
        moved = loop.steps
        loop.set_goal(np.array([0.3, 0.3, 0.3]), np.array([0.0, 1.0, 0.0, 0.0]))
        stopped = wait_for(lambda: len(done) == 2 and done[1], what="the stop")
        assert (stopped.success, stopped.reason) == (False, "stopped") and loop.source_name == "teleop"
        assert 5 <= stopped.steps <= moved - began + 2, "it stopped before the next step or the one after"
        target = loop.call(lambda env: env.target_pose()[0])
        assert np.linalg.norm(loop.goal_pos - target) < 0.05 and np.linalg.norm(loop.goal_pos - [0.3, 0.3, 0.3]) > 0.05

        loop.run_agent(ExpertAgent(physics_env), drawer, drawer.train[0], 240, done.append).result(5)
        loop.stop_agent().result(5)
        assert done[2].reason == "stopped" and loop.source_name == "teleop"
    finally:
        loop.stop()


def test_the_expert_goes_on_from_where_a_rollout_stopped(physics_env):
    """A rollout ends at success: the open hand still around a block it turned, or an unstacked block
    still in the hand. The next skill must neither grab the first nor drop the second."""
    rotate, press, lift = get_task("rotate_red_block_left"), get_task("turn_on_green_light"), get_task("lift_red_block_table")
    scene = sample_start(rotate, np.random.default_rng(4))
    scene.lights["green"] = False
    physics_env.reset(scene=scene)
    for task in (rotate, press, lift):
        result = rollout(physics_env, ExpertAgent(physics_env), task, task.train[0], 240)
        assert result.success, (task.name, result)

    unstack = get_task("unstack_block")
    physics_env.reset(scene=sample_start(unstack, np.random.default_rng(1)))
    top, bottom = next(iter(symbolic(snapshot(physics_env)).stacked_on.items()))
    assert rollout(physics_env, ExpertAgent(physics_env), unstack, "unstack", 240).success
    assert snapshot(physics_env).held() == top, "the rollout stopped with the block just lifted off"
    lift = get_task(f"lift_{bottom}_block_table")
    assert rollout(physics_env, ExpertAgent(physics_env), lift, "lift", 240).success
    assert symbolic(snapshot(physics_env)).location[top] == "table", "it was set down first"


@pytest.mark.parametrize("name", ["stack_block", "unstack_block"])
def test_the_expert_builds_the_tower_the_effect_names(physics_env, name):
    """The planner predicts with the effects: what stacking does in simulation is what they say."""
    task = get_task(name)
    for seed in range(4):
        physics_env.reset(scene=sample_start(task, np.random.default_rng([seed, 11])))
        predicted = apply_effects(symbolic(snapshot(physics_env)), task.effects)
        assert run_task(physics_env, task, finish=True).success
        after = symbolic(snapshot(physics_env))
        assert after.stacked_on == predicted.stacked_on and after.held == predicted.held, (seed, after, predicted)


def test_a_crashing_agent_ends_its_rollout_not_the_simulation(physics_env):
    class Broken:
        phase = "learned"

        def reset(self, instruction, obs, task=None):
            pass

        def act(self, obs):
            raise ZeroDivisionError("a bug in the model")

        def info(self):
            return {}

    task, _ = _start(physics_env, "turn_on_red_light", seed=3)
    loop = SimLoop(physics_env)
    done = []
    loop.start()
    try:
        loop.run_agent(Broken(), task, task.train[0], 240, done.append).result(5)
        result = wait_for(lambda: done and done[0], timeout=20, what="the failed rollout")
        assert (result.success, result.reason) == (False, "error") and "ZeroDivisionError" in result.error
        steps = loop.steps
        wait_for(lambda: loop.steps > steps + 3, what="the simulation to go on")
        assert loop.source_name == "teleop"
    finally:
        loop.stop()
