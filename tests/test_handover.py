import numpy as np
import pytest

from hulc2_app.tasks import skills
from hulc2_app.tasks.catalog import CATALOG, get_task
from hulc2_app.tasks.episode import rollout
from hulc2_app.tasks.expert import ExpertAgent
from hulc2_app.tasks.handover import REACHED, HandoverError, approach_to_handover
from hulc2_app.tasks.oracle import task_done
from hulc2_app.tasks.start_states import sample_start
from hulc2_app.tasks.symbolic import snapshot


@pytest.mark.parametrize("index", range(len(CATALOG)), ids=[t.name for t in CATALOG])
def test_every_task_is_handed_over_near_its_object_undone_and_the_expert_finishes_it(physics_env, index):
    env, task = physics_env, CATALOG[index]
    rng = np.random.default_rng([5, index])
    env.reset(scene=sample_start(task, rng))
    start = snapshot(env)
    handover = approach_to_handover(env, task, rng)
    assert 0 < handover.steps <= 250
    assert handover.distance <= REACHED
    assert not task_done(task, start, snapshot(env))
    if task.kind in ("lift", "rotate"):  # a few cm above the block, not yet holding it
        block = env.block_pose(task.param("block"))[0]
        assert np.linalg.norm(handover.tcp[:2] - block[:2]) < 0.02 and 0.04 < handover.tcp[2] - block[2] < 0.08
        assert snapshot(env).held() is None
    if task.kind in ("place", "stack"):  # still holding the block, above where it goes
        assert snapshot(env).held() is not None
    result = rollout(env, ExpertAgent(env), task, task.eval[0], 180)
    assert result.success, result


def test_an_approach_ends_at_the_skills_handover_waypoint_and_goes_no_further(physics_env):
    env, task = physics_env, get_task("open_drawer")
    rng = np.random.default_rng(1)
    env.reset(scene=sample_start(task, rng))
    marked = [w for w in skills.for_task(task, env, 0.0, np.random.default_rng(1)) if w.handover]
    assert len(marked) == 1
    drawer = env.drawer()
    approach_to_handover(env, task, rng)
    assert np.linalg.norm(env.tcp_pose()[0] - marked[0].pos) < REACHED
    assert abs(env.drawer() - drawer) < 0.005  # the pull has not begun


def test_a_skill_that_marks_no_handover_or_runs_too_long_is_refused(physics_env, monkeypatch):
    env, task = physics_env, get_task("turn_on_red_light")
    env.reset(scene=sample_start(task, np.random.default_rng(2)))
    with pytest.raises(HandoverError, match="more than 5 steps"):
        approach_to_handover(env, task, max_steps=5)
    env.reset(scene=sample_start(task, np.random.default_rng(2)))
    unmarked = skills.RegisteredSkill(lambda env, **_: skills.rise(env), False)
    monkeypatch.setitem(skills.SKILLS, "light", unmarked)
    with pytest.raises(HandoverError, match="marks no handover"):
        approach_to_handover(env, task)
