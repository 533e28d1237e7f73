"""The oracle says "not done" when nothing happened or when another task's skill ran."""

import numpy as np
import pytest

from hulc2_app.tasks.catalog import CATALOG
from hulc2_app.tasks.expert import run_task
from hulc2_app.tasks.oracle import detect, task_done
from hulc2_app.tasks.start_states import sample_start
from hulc2_app.tasks.symbolic import satisfied, snapshot, symbolic


def _start(env, task, index):
    env.reset(scene=sample_start(task, np.random.default_rng([7, index])))
    return snapshot(env)


@pytest.mark.parametrize("index", range(len(CATALOG)), ids=[t.name for t in CATALOG])
def test_doing_nothing_is_not_done(physics_env, index):
    task = CATALOG[index]
    start = _start(physics_env, task, index)
    hold = np.zeros(7)
    hold[6] = physics_env.gripper_command
    for _ in range(30):
        physics_env.step(hold)
    now = snapshot(physics_env)
    assert not task_done(task, start, now)
    assert detect(start, now) == []


@pytest.mark.parametrize("index", range(len(CATALOG)), ids=[t.name for t in CATALOG])
def test_another_tasks_skill_does_not_count(physics_env, index):
    task = CATALOG[index]
    start = _start(physics_env, task, index)
    state = symbolic(start)
    others = [t for t in CATALOG if t.category != task.category and satisfied(state, t.requires)]
    assert others, f"no other task is feasible from {task.name}'s start state"
    wrong = others[index % len(others)]
    run = run_task(physics_env, wrong)
    now = snapshot(physics_env)
    assert not task_done(task, start, now), f"{wrong.name}'s skill was judged as {task.name}"
    if run.success:
        assert wrong.name in detect(start, now)
