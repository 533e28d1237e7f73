import pytest

from hulc2_app.sim.layout import BLOCKS, LIGHTS
from hulc2_app.tasks.catalog import CATALOG, CATEGORIES, TASKS, get_task


def test_every_design_task_is_in_the_catalog():
    expected = {"open_drawer", "close_drawer", "move_slider_left", "move_slider_right", "stack_block", "unstack_block"}
    for color in LIGHTS:
        expected |= {f"turn_on_{color}_light", f"turn_off_{color}_light"}
    for block in BLOCKS:
        expected |= {f"lift_{block}_block_{s}" for s in ("table", "drawer", "drawer_top", "slider", "container")}
        expected |= {f"rotate_{block}_block_{d}" for d in ("left", "right")}
        expected |= {f"push_{block}_block_{d}" for d in ("left", "right")}
    expected |= {f"place_in_{s}" for s in ("drawer", "drawer_top", "slider", "container")}
    assert set(TASKS) == expected
    assert len(CATALOG) == len(TASKS)


def test_language_templates():
    all_train = [s for t in CATALOG for s in t.train]
    assert len(all_train) == len(set(all_train)), "paraphrases must identify their task"
    for task in CATALOG:
        assert len(task.train) >= 3 and len(task.eval) >= 1
        assert not set(task.eval) & set(all_train), f"{task.name}: evaluation paraphrase seen in training"
        assert task.category in CATEGORIES
        assert task.requires and task.effects


def test_unknown_task_names_the_known_ones():
    with pytest.raises(KeyError, match="open_drawer"):
        get_task("open_the_fridge")


def test_preconditions_and_effects_are_typed_facts():
    from hulc2_app.tasks.facts import Effect, Precondition

    for task in CATALOG:
        assert all(isinstance(f, Precondition) for f in task.requires), task.name
        assert all(isinstance(f, Effect) for f in task.effects), task.name


def test_stack_and_unstack_say_which_blocks():
    """The planner needs to know the outcome: the effects name the same blocks every time."""
    from hulc2_app.tasks.facts import Hold, Moved
    from hulc2_app.tasks.symbolic import SymbolicState, apply_effects, holds, satisfied, stack_base, stack_top

    room = {b: {1: True, -1: True} for b in BLOCKS}
    state = SymbolicState(False, False, dict.fromkeys(LIGHTS, False), dict.fromkeys(BLOCKS, "table"), {}, None, room)
    held = apply_effects(state, (Hold("pink"),))
    assert held.held == "pink" and held.location["pink"] == "robot"
    assert stack_base(held) == "red"
    stacked = apply_effects(held, get_task("stack_block").effects)
    assert stacked.stacked_on == {"pink": "red"} and stacked.held is None and stacked.location["pink"] == "block"
    assert not holds(stacked, get_task("lift_red_block_table").requires[2])  # red is not clear any more
    assert stack_top(stacked) == "pink"
    assert satisfied(stacked, get_task("unstack_block").requires)
    unstacked = apply_effects(stacked, get_task("unstack_block").effects)
    assert unstacked.stacked_on == {} and unstacked.location["pink"] == "table"
    assert apply_effects(unstacked, (Moved("red"),)).room["blue"] == {1: False, -1: False}
    with pytest.raises(TypeError, match="not a precondition"):
        holds(state, Moved("red"))
    with pytest.raises(TypeError, match="not an effect"):  # the untyped tuples of old are refused, not misread
        apply_effects(state, (("drawer_open", True),))
