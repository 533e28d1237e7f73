"""Plans carried out in closed loop in the real simulation (the scripted expert acting, the oracle judging),
retries and replans, and the `plan` and `eval --abstract` commands."""

from __future__ import annotations

import json

import pytest

from hulc2_app.cli import main
from hulc2_app.evaluate.abstract import unmet_facts
from hulc2_app.planning.closed_loop import LoopConfig, observe, run_plan, seeded_scene
from hulc2_app.planning.factory import make_planner
from hulc2_app.tasks.chains import default_attempt
from hulc2_app.tasks.episode import RolloutResult

TIDY = {"drawer_open": False, "location": {b: ["drawer", "slider", "container", "drawer_top"]
                                           for b in ("red", "blue", "pink")}}


@pytest.mark.parametrize(("instruction", "seed", "expect"), [
    ("turn off all the lights", 1, {"lights": {"red": False, "green": False, "blue": False}}),
    ("put the red block in the drawer and close it", 10, {"location": {"red": "drawer"}, "drawer_open": False}),
    ("stack the blue block on the red block, then slide the door to the right", 0,
     {"stacked_on": {"blue": "red"}, "slider_left": False}),
])
def test_offline_plans_reach_their_end_state_with_the_expert(physics_env, instruction, seed, expect):
    physics_env.reset(scene=seeded_scene(seed))
    assert unmet_facts(expect, observe(physics_env))  # not so at the start
    result = run_plan(physics_env, make_planner("offline"), instruction, default_attempt(physics_env))
    assert result.done and not result.replans, result.to_dict()
    assert unmet_facts(expect, observe(physics_env)) == []
    assert [a.success for a in result.attempts] == [True] * len(result.plans[0].steps)


def test_a_failed_subtask_is_retried_then_replanned_from_the_scene_as_it_is(physics_env):
    physics_env.reset(scene=seeded_scene(1))  # red and green lights on
    expert = default_attempt(physics_env)
    failures = {"turn_off_green_light": 2}  # the agent fails this one twice, then works

    def flaky(task) -> RolloutResult:
        if failures.get(task.name, 0):
            failures[task.name] -= 1
            return RolloutResult(task.name, "turn off the green light", False, 180, "budget")
        return expert(task)

    result = run_plan(physics_env, make_planner("offline"), "turn off all the lights and open the drawer", flaky,
                      LoopConfig(max_retries=1, max_replans=1))
    assert result.done
    assert [(a.task, a.success, a.retry, a.plan) for a in result.attempts] == [
        ("turn_off_red_light", True, 0, 0), ("turn_off_green_light", False, 0, 0),
        ("turn_off_green_light", False, 1, 0),  # the retry
        ("turn_off_green_light", True, 0, 1), ("open_drawer", True, 0, 1)]  # the new plan keeps the rest
    assert "turn_off_green_light" in result.replans[0]["why"] and result.in_row == 1
    assert [s.task for s in result.plans[1].steps] == ["turn_off_green_light", "open_drawer"]

    physics_env.reset(scene=seeded_scene(1))
    failures["turn_off_red_light"] = 99  # never works: bounded
    result = run_plan(physics_env, make_planner("offline"), "turn off all the lights", flaky,
                      LoopConfig(max_retries=1, max_replans=1))
    assert not result.done and len(result.attempts) == 4 and "no replans left" in result.stopped


def _main(capsys, *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def test_plan_command(capsys):
    code, out, _ = _main(capsys, "plan", "tidy up", "--seed", "9", "--json")
    plan = json.loads(out)
    assert code == 0 and plan["backend"] == "offline" and plan["state"].startswith("state = {'drawer': 'closed'")
    assert plan["calls"] == ["open_drawer()", "pick_and_place('red_block', 'drawer')", "close_drawer()"]
    assert plan["steps"][1] == {"call": "pick_and_place('red_block', 'drawer')", "task": "lift_red_block_table",
                                "instruction": "lift the red block from the table"}
    code, out, err = _main(capsys, "plan", "juggle the blocks", "--seed", "9")
    assert code == 2 and "does not understand 'juggle the blocks'" in err


def test_eval_abstract_command(capsys, tmp_path):
    cases = tmp_path / "cases.json"
    cases.write_text(json.dumps([{"instruction": "tidy up", "seed": 9, "expect": TIDY},
                                 {"instruction": "turn on the red light", "seed": 9, "expect": {"lights": {"red": True}}},
                                 {"instruction": "fly away", "seed": 9, "expect": {"hand_free": True}}]))
    code, out, err = _main(capsys, "eval", "--agent", "expert", "--abstract", str(cases), "--json", "--quiet")
    assert code == 0, err
    summary = json.loads(out)["abstract"][0]
    assert summary["cases"] == 3 and summary["plans_parse"] == pytest.approx(2 / 3)
    assert summary["end_state_success"] == pytest.approx(2 / 3)  # the one without a plan fails
    assert [r["in_row"] for r in summary["results"]] == [4, 1, 0]
    assert "does not understand 'fly away'" in summary["results"][2]["stopped"]
    cases.write_text(json.dumps([{"instruction": "tidy up", "seed": 9, "expect": {"location": {"green": "drawer"}}}]))
    code, _, err = _main(capsys, "eval", "--agent", "expert", "--abstract", str(cases))
    assert code == 2 and "case 0: expect location" in err


def test_plan_execution_is_driven_a_subtask_at_a_time():
    """The step-wise API the app's sim thread can drive: next(state) -> subtask, report(verdict, state)."""
    from hulc2_app.planning.closed_loop import PlanExecution
    from hulc2_app.tasks.catalog import get_task
    from hulc2_app.tasks.symbolic import apply_effects, symbolic_from_layout

    state = symbolic_from_layout(seeded_scene(1))  # red and green lights on
    execution = PlanExecution(make_planner("offline"), "turn off all the lights", state)
    step = execution.next(state)
    assert step.task == "turn_off_red_light" and step.instruction == "turn off the red light"
    state = apply_effects(state, get_task(step.task).effects)
    execution.report(RolloutResult(step.task, step.instruction, True, 30), state)
    # someone else turned the green light off meanwhile: nothing is left, the plan is done without replanning
    state = apply_effects(state, get_task("turn_off_green_light").effects)
    assert execution.next(state) is None
    assert execution.result.done and execution.result.replans == [{"after": 1, "why": (
        "before push_button('green') (turn_off_green_light): the green light must be on")}]


def test_the_end_state_is_checked_once_every_subtask_succeeded():
    """A later subtask undid an earlier one (the policy pressed the red button again): planned again."""
    from hulc2_app.planning.closed_loop import PlanExecution
    from hulc2_app.tasks.catalog import get_task
    from hulc2_app.tasks.symbolic import apply_effects, symbolic_from_layout

    state = symbolic_from_layout(seeded_scene(1))  # red and green on
    execution = PlanExecution(make_planner("offline"), "tidy up and then open the drawer, turn off all the lights",
                              state)
    while (step := execution.next(state)) is not None and len(execution.result.attempts) < 12:
        state = apply_effects(state, get_task(step.task).effects)
        if step.task == "turn_off_green_light":
            state = apply_effects(state, get_task("turn_on_red_light").effects)
        execution.report(RolloutResult(step.task, step.instruction, True, 30), state)
    result = execution.result
    assert result.done and len(result.replans) == 1 and "push_button('red')" in result.replans[0]["why"]
    assert [s.task for s in result.plans[1].steps] == ["turn_off_red_light"]  # not tidying or the drawer again
    assert state.drawer_open and not any(state.lights.values())
