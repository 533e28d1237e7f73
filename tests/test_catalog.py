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
