"""The offline planner: the forms it reads, its grounding in the scene's state, and what it refuses."""

from __future__ import annotations

import pytest

from hulc2_app.planning.api import PlanError
from hulc2_app.planning.closed_loop import seeded_scene
from hulc2_app.planning.offline import NotUnderstood, OfflinePlanner, understand
from hulc2_app.tasks.catalog import get_task
from hulc2_app.tasks.symbolic import apply_effects, symbolic_from_layout


def _state(seed: int):
    return symbolic_from_layout(seeded_scene(seed))


def _tasks(instruction: str, seed: int) -> list[str]:
    return [s.task for s in OfflinePlanner().plan(instruction, _state(seed)).steps]


def test_abstract_forms_are_read_as_goals_in_the_order_said():
    goals = understand("Turn on the red and blue lamps, then put the pink block in the drawer and close it. "
                       "Finally slide the door to the left, in this order")
    assert [(g.kind, g.args) for g in goals] == [("light", ("red", True)), ("light", ("blue", True)),
                                                 ("put", ("pink", "drawer")), ("drawer", (False,)),
                                                 ("task", ("move_slider_left",))]
    # a catalog wording with "and" inside stays one task; a clause without a verb borrows the last one
    assert [g.args for g in understand("grasp the red block in the drawer and lift it")] == [("lift_red_block_drawer",)]
    assert [g.args for g in understand("put the blue block on top of the drawer and the red one in the container")
            ][:1] == [("blue", "drawer_top")]
    assert [g.args for g in understand("put the red block in the container and the blue block on the pink block")] \
        == [("red", "container"), ("blue", "pink")]


def test_a_place_named_before_is_what_in_it_inside_and_there_mean():
    """"Open the drawer, put the red block in it and close it": the place said last, by a catalog wording too."""
    assert [(g.kind, g.args) for g in understand("open the drawer, put the red block in it and close it")] == [
        ("task", ("open_drawer",)), ("put", ("red", "drawer")), ("drawer", (False,))]
    assert [g.args for g in understand("open the drawer and put the pink block inside")][1] == ("pink", "drawer")
    assert [g.args for g in understand("put the blue block on top of the drawer, then the red block there")] == [
        ("blue", "drawer_top"), ("red", "drawer_top")]
    assert [(g.kind, g.args) for g in understand("take the red block out of the drawer, then close it again")] == [
        ("lift", ("red",)), ("drawer", (False,))]
    with pytest.raises(NotUnderstood, match="put the pink block inside"):  # no place said before
        understand("put the pink block inside")


def test_lights_skip_what_already_holds():
    # seed 1: red and green on, blue off
    assert _tasks("turn off all the lights", 1) == ["turn_off_red_light", "turn_off_green_light"]
    plan = OfflinePlanner().plan("switch on every light", _state(1))
    assert [s.task for s in plan.steps] == ["turn_on_blue_light"]
    assert plan.skipped == ["the red light is on already", "the green light is on already"]


def test_preconditions_are_added():
    # seed 0: drawer closed; the drawer is opened before the block goes in
    assert _tasks("put the red block in the drawer", 0) == ["open_drawer", "lift_red_block_table", "place_in_drawer"]
    # seed 13: the red block is behind the sliding door
    assert _tasks("put the red block in the container", 13) == ["lift_red_block_slider", "place_in_container"]
    # a held block is put away before a button is pressed; a stack is taken apart before its lower block moves
    held = apply_effects(_state(0), get_task("lift_pink_block_table").effects)
    plan = OfflinePlanner().plan("turn on the green light", held)
    assert [s.task for s in plan.steps] == ["place_in_container", "turn_on_green_light"]
    stacked = apply_effects(apply_effects(_state(0), get_task("lift_blue_block_table").effects),
                            get_task("stack_block").effects)  # blue on red
    assert [s.task for s in OfflinePlanner().plan("put the red block in the container", stacked).steps] == [
        "unstack_block", "lift_red_block_table", "place_in_container"]


def test_tidy_up_stores_every_loose_block_and_closes_the_drawer():
    plan = OfflinePlanner().plan("tidy up the workspace and turn off all the lights", _state(1))
    assert [c.code for c in plan.calls] == [
        "open_drawer()", "pick_and_place('red_block', 'drawer')", "pick_and_place('blue_block', 'slider')",
        "pick_and_place('pink_block', 'slider')", "close_drawer()", "push_button('red')", "push_button('green')"]
    assert len(plan.steps) == 10
    assert plan == OfflinePlanner().plan("tidy up the workspace and turn off all the lights", _state(1))  # deterministic
    # seed 9: the blue block is in the cabinet, the pink one on the drawer: only the red one is loose
    assert _tasks("tidy up", 9) == ["open_drawer", "lift_red_block_table", "place_in_drawer", "close_drawer"]


def test_what_it_cannot_read_or_do_is_refused_plainly():
    with pytest.raises(NotUnderstood, match="does not understand 'make me a sandwich'"):
        OfflinePlanner().plan("open the drawer and make me a sandwich", _state(0))
    with pytest.raises(PlanError, match="empty"):
        understand("  ")
    with pytest.raises(PlanError, match="'put everything in the drawer'.*no room for the blue block in the drawer"):
        OfflinePlanner().plan("put everything in the drawer", _state(0))
    with pytest.raises(PlanError, match="no catalog task puts a block down on the table"):
        OfflinePlanner().plan("put the blue block on the table", _state(2))


def test_replanning_starts_at_the_failed_goal_from_the_new_state():
    planner = OfflinePlanner()
    plan = planner.plan("turn off all the lights and then open the drawer", _state(1))
    # the red light went off but the green one did not: the replan keeps the rest of the instruction
    now = apply_effects(_state(1), get_task("turn_off_red_light").effects)
    again = planner.replan(plan, 1, now)
    assert [s.task for s in again.steps] == ["turn_off_green_light", "open_drawer"]


def test_what_is_unfinished_is_what_the_instruction_asked_that_does_not_hold():
    planner = OfflinePlanner()
    plan = planner.plan("open the drawer, put the pink block in the drawer, close the drawer, then turn on the red "
                        "light", _state(10))
    end = _state(10)  # as if nothing had happened: the drawer was closed all along, the pink block is on the table
    assert [s.task for s in planner.unfinished(plan, end).steps] == [  # the drawer closed again after the block
        "open_drawer", "lift_pink_block_table", "place_in_drawer", "close_drawer", "turn_on_red_light"]
    done = apply_effects(apply_effects(apply_effects(apply_effects(apply_effects(
        end, get_task("open_drawer").effects), get_task("lift_pink_block_table").effects),
        get_task("place_in_drawer").effects), get_task("close_drawer").effects), get_task("turn_on_red_light").effects)
    assert planner.unfinished(plan, done).steps == []  # the opened drawer is closed as asked later: not "unfinished"
    rotate = planner.plan("rotate the red block to the left", _state(0))
    assert planner.unfinished(rotate, _state(0)).steps == []  # an action, not a fact to check


def test_an_empty_or_huge_instruction_is_refused_before_any_planning():
    from hulc2_app.planning.llm import LLMConfig, LLMPlanner

    # nothing listens on port 9: a request would fail only after its retries, the check comes first
    llm = LLMPlanner(LLMConfig(base_url="http://127.0.0.1:9/v1", model="m", retries=0, timeout_s=5))
    for planner in (OfflinePlanner(), llm):
        for text in ("", "   ", "turn off the lights and " * 100):
            with pytest.raises(PlanError, match="empty|characters; at most"):
                planner.plan(text, _state(0))


def test_a_block_in_the_way_is_moved_elsewhere_first_unless_the_instruction_put_it_there():
    pink_in_container = apply_effects(apply_effects(_state(0), get_task("lift_pink_block_table").effects),
                                      get_task("place_in_container").effects)
    assert pink_in_container.location["pink"] == "container"
    tasks = [s.task for s in OfflinePlanner().plan("put the red block in the container", pink_in_container).steps]
    assert tasks[0] == "lift_pink_block_container" and tasks[1].startswith("place_in_") and tasks[1] != \
        "place_in_container" and tasks[2:] == ["lift_red_block_table", "place_in_container"]
    # the pink block goes where the instruction puts nothing: not on top of the drawer, which it fills next
    plan = OfflinePlanner().plan("put the red block in the container and the blue block on top of the drawer",
                                 pink_in_container)
    assert [s.task for s in plan.steps][1] != "place_in_drawer_top"
    with pytest.raises(PlanError, match="no room for the red block in the container: it holds the blue block"):
        OfflinePlanner().plan("put the blue block in the container, then the red block in the container",
                              _state(0))
