"""The plan parser's whitelist, the skill API's grounding in the symbolic state, and the prompt's format."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from hulc2_app.planning.api import STOP, PlanError, SkillCall, ground
from hulc2_app.planning.closed_loop import seeded_scene
from hulc2_app.planning.parser import MAX_CALLS, PlanParseError, parse_plan
from hulc2_app.planning.prompt import EXAMPLES, build_prompt, state_dict, state_line
from hulc2_app.tasks.symbolic import symbolic_from_layout


def _rejected(text: str, **kwargs) -> PlanParseError:
    with pytest.raises(PlanParseError) as caught:
        parse_plan(text, **kwargs)
    return caught.value


def test_a_plan_is_read_past_echoes_fences_and_comments_up_to_the_stop_marker():
    text = ("state = {'drawer': 'closed'}\n```python\n# put it away.\nopen_drawer()\n"
            "pick_and_place(obj='red', loc='drawer')\n```\npush_button( \"green\" )\n" + STOP +
            "\nimport os\n")
    calls = parse_plan(text)
    assert [c.code for c in calls] == ["open_drawer()", "pick_and_place('red_block', 'drawer')", "push_button('green')"]
    assert [c.line for c in calls] == [4, 5, 7]
    # the model going on with a next example ends the plan there
    assert len(parse_plan("close_drawer()\nstate = {}\n# more.\nopen_drawer()\n")) == 1


@pytest.mark.parametrize(("text", "line", "reason"), [
    ("open_drawer()\nimport os\n", 2, "imports are not allowed"),
    ("os.system('ls')", 1, "attribute access"),
    ("open_drawer()\nopen_drawer().close()", 2, "attribute access"),
    ("eval('open_drawer()')", 1, "eval is not a skill of the API"),
    ("pick_and_place('green_block', 'drawer')", 1, "unknown object 'green_block'"),
    ("pick_and_place('red_block', 'fridge')", 1, "unknown place 'fridge'"),
    ("pick_and_place(obj, 'drawer')", 1, "quoted names"),
    ("push_button(color())", 1, "quoted names"),
    ("x = open_drawer()", 1, "assign statements are not allowed"),
    ("open_drawer", 1, "a bare name"),
    ("open_drawer('now')", 1, "takes no arguments"),
    ("rotate('red_block')", 1, "takes 2 arguments"),
])
def test_anything_but_a_skill_call_is_refused_with_its_line(text, line, reason):
    error = _rejected(text)
    assert error.line == line and reason in str(error)
    assert text.splitlines()[line - 1].strip() in str(error)  # the offending line is quoted


def test_generated_code_is_never_executed(tmp_path: Path):
    marker = tmp_path / "ran"
    for text in (f"__import__('pathlib').Path({str(marker)!r}).touch()",
                 f"open_drawer()\nopen({str(marker)!r}, 'w')", f"lift([open({str(marker)!r}, 'w')])"):
        _rejected(text)
    assert not marker.exists()


def test_huge_and_endless_answers_are_refused():
    error = _rejected("open_drawer()\n" * (MAX_CALLS + 5))
    assert error.line == MAX_CALLS + 1 and "does not stop" in str(error)
    assert "longer than" in str(_rejected("# " + "x" * 5000))
    assert "longer than 200" in str(_rejected("push_button('" + "r" * 300 + "')"))
    # cut off at the token limit before the stop marker: refused even though every line is a call
    error = _rejected("open_drawer()\npush_button('red')", complete=False)
    assert error.line == 2 and "cut off" in str(error)
    assert len(parse_plan(f"open_drawer()\n{STOP}", complete=False)) == 1


def test_calls_ground_to_catalog_tasks_in_the_state_they_leave():
    state = symbolic_from_layout(seeded_scene(1))  # drawer closed, red and green lights on, blocks on the table
    steps, skipped, end = ground(parse_plan("open_drawer()\nopen_drawer()\npick_and_place('red', 'drawer')\n"
                                            "push_button('red')\npush_button('red')\nstack('pink', 'blue')"), state)
    assert [s.task for s in steps] == ["open_drawer", "lift_red_block_table", "place_in_drawer", "turn_off_red_light",
                                       "turn_on_red_light", "lift_pink_block_table", "stack_block"]
    assert skipped == ["open_drawer()"]  # already open by then
    assert steps[1].instruction == "lift the red block from the table"
    assert end.location["red"] == "drawer" and end.stacked_on == {"pink": "blue"}


def test_a_call_whose_precondition_fails_names_its_line():
    state = symbolic_from_layout(seeded_scene(1))
    with pytest.raises(PlanError, match=r"line 2, pick_and_place\('red_block', 'drawer'\).*drawer must be open"):
        ground(parse_plan("push_button('red')\npick_and_place('red', 'drawer')"), state)
    with pytest.raises(PlanError, match="first clear block on the table.*red"):
        ground([SkillCall("stack", ("pink_block", "blue_block"))], symbolic_from_layout(seeded_scene(0)))


def test_the_prompt_states_the_live_scene_in_the_examples_format():
    state = symbolic_from_layout(seeded_scene(2))
    prompt = build_prompt("Turn off all the lights.", state)
    assert prompt.endswith(f"{state_line(state)}\n# Turn off all the lights.\n")
    assert prompt.count(STOP) == len(EXAMPLES)
    for example in EXAMPLES:
        first = example.splitlines()[0]
        assert set(ast.literal_eval(first.removeprefix("state = "))) == set(state_dict(state))
        assert parse_plan(example.split("\n", 2)[2])  # each example's calls pass the parser


def test_an_edited_plan_is_parsed_and_grounded_like_a_completion():
    from hulc2_app.planning.plan import plan_from_text

    state = symbolic_from_layout(seeded_scene(1))
    plan = plan_from_text("my own plan", "push_button('red')\nmove_slider('left')\n", state)
    assert [s.task for s in plan.steps] == ["turn_off_red_light", "move_slider_left"]
    assert plan.backend == "edited" and plan.to_dict()["state"] == state_line(state)
    with pytest.raises(PlanParseError, match="line 2"):
        plan_from_text("my own plan", "push_button('red')\nrm -rf /\n", state)
