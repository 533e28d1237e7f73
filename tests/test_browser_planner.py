"""Planning in the Agent tab in a real browser (headless Chromium, Playwright): type an abstract instruction,
Plan it, see its skill calls and the subtask each becomes, Run plan with the scripted expert, and watch a row
per subtask get its verdict until the plan is done."""

from __future__ import annotations

import time

import pytest
from helpers import wait_for
from helpers.browser import served_app, shot

from hulc2_app.planning.closed_loop import observe, seeded_scene


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    with served_app(tmp_path_factory.mktemp("ui-planner")) as app:
        yield app


def _field(page, label: str, tag: str):
    """viser's label is not tied to its input: the input in the visible label's row."""
    return page.locator(f"label:text-is('{label}'):visible").locator(f"xpath=ancestor::div[.//{tag}][1]//{tag}")


def test_plan_an_abstract_instruction_edit_nothing_and_run_it(app, browser, tmp_path):
    agent = app.controller.agent
    agent.set_kind("expert")
    app.agent.kind.value = "expert"
    loop = app.controller.teleop.loop

    def seeded(env):  # red and green lights on
        loop.obs = env.reset(scene=seeded_scene(1))
        loop.sync_goal_to_target()
        loop.gripper = 1.0

    loop.call(seeded)
    page = browser.new_page(viewport={"width": 960, "height": 1400})
    page.goto(app.url)
    page.get_by_role("tab", name="Agent").wait_for(timeout=60000)
    page.get_by_role("tab", name="Agent").click()
    page.get_by_text("the scripted skills").first.wait_for(timeout=30000)

    # nothing runs and nothing is planned yet: neither Stop nor Run plan can be pressed
    assert page.get_by_role("button", name="Stop", exact=True).is_disabled()
    assert page.get_by_role("button", name="Run plan", exact=True).is_disabled()
    field = _field(page, "Instruction", "input")
    field.fill("turn off all the lights")
    field.press("Enter")
    wait_for(lambda: app.agent.text.value == "turn off all the lights", what="the instruction field")
    page.get_by_role("button", name="Plan it", exact=True).click()
    box = _field(page, "Skill calls", "textarea")
    wait_for(lambda: box.input_value() == "push_button('red')\npush_button('green')", timeout=30, what="the plan's calls")
    page.get_by_text("turn off the green light").first.wait_for(timeout=10000)  # the subtask under its call
    page.get_by_text("turn_off_red_light").first.wait_for(timeout=10000)
    # what the instruction asks and holds already is said, also once the plan box's calls were checked again
    wait_for(lambda: "the blue light is off already" in app.agent.plan_steps.content, what="the skipped goal")
    time.sleep(1.0)
    assert "the blue light is off already" in app.agent.plan_steps.content
    page.get_by_text("the blue light is off already").first.wait_for(timeout=10000)

    page.get_by_role("button", name="Run plan", exact=True).click()
    page.get_by_text("done: every subtask succeeded").first.wait_for(timeout=60000)
    status = agent.status()["plan"]
    assert [(r["task"], r["result"]) for r in status["rows"]] == [("turn_off_red_light", "success"),
                                                                ("turn_off_green_light", "success")]
    assert page.get_by_text("success", exact=True).count() >= 2  # each row's verdict
    assert not any(loop.call(observe).lights.values())
    assert loop.source_name == "teleop"
    shot(page, "agent-plan", tmp_path)
    page.close()
