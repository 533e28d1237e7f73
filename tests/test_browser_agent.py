"""The Agent tab in a real browser (headless Chromium, Playwright): type an instruction, Run, and watch the
HULC++ agent with the demo checkpoints: its phase, the heatmap on the static camera, the oracle's verdict."""

from __future__ import annotations

import time
from io import BytesIO
from pathlib import Path

import numpy as np
import pytest
from helpers import wait_for
from helpers.browser import served_app, shot
from PIL import Image

from hulc2_app.tasks.catalog import get_task
from hulc2_app.ui.agent_tab import overlay
from hulc2_app.ui.images import heat_overlay

DEMOS = Path(__file__).parents[1] / "models"
TASK = get_task("lift_red_block_table")


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    demos = ("demo-affordance", "demo-gripper-encoder", "demo-policy")
    with served_app(tmp_path_factory.mktemp("ui-agent"), demos) as app:
        app.controller.agent.max_steps = 8  # the approach, then a few policy steps: the test is about the tab
        yield app


def _pixels(png: bytes) -> np.ndarray:
    return np.asarray(Image.open(BytesIO(png)).convert("RGB")).astype(int)


def test_type_an_instruction_run_it_and_watch_the_agent(app, browser, tmp_path):
    page = browser.new_page(viewport={"width": 960, "height": 1000})
    page.goto(app.url)
    page.get_by_role("tab", name="Agent").wait_for(timeout=60000)
    page.get_by_role("tab", name="Agent").click()
    page.get_by_text("acts with").first.wait_for(timeout=30000)
    page.locator("code:visible", has_text="demo-policy").first.wait_for(timeout=10000)  # the active models by name

    # viser's label is not tied to its input: take the input in the visible label's row
    field = page.locator("label:text-is('Instruction'):visible").locator("xpath=ancestor::div[.//input][1]//input")
    field.fill(TASK.eval[0])
    field.press("Enter")
    wait_for(lambda: app.agent.text.value == TASK.eval[0], what="the instruction field")
    page.get_by_text(f"judged by the oracle as: {TASK.name}").first.wait_for(timeout=30000)
    page.get_by_role("button", name="Run", exact=True).click()

    # the approach lasts ~2 s, which a software-rendering browser on a busy machine may not show in time;
    # the phase after it stays, and so does the count of approach steps
    page.get_by_text("phase policy").first.wait_for(timeout=60000)  # the first run loads the models
    page.get_by_text("approach steps (outside the budget)").first.wait_for(timeout=10000)
    page.get_by_text("px from the TCP").first.wait_for(timeout=10000)
    # the live status sits where the eye is during a run: above the Chain and Plan folders, in view
    status_box = page.get_by_text("phase policy").first.bounding_box()
    chain_box = page.get_by_text("Chain seed").first.bounding_box()
    assert status_box["y"] < chain_box["y"] and status_box["y"] + status_box["height"] < 1000, (status_box, chain_box)
    page.get_by_text("not done within the budget of 8 steps").or_(page.get_by_text("success: the oracle saw")).first \
        .wait_for(timeout=30000)
    status = app.controller.agent.status()
    assert status["verdict"] is not None and status["steps"] <= 8 and status["approach_steps"] > 0
    assert app.controller.teleop.loop.source_name == "teleop"

    # the image shows the heatmap and its argmax on the camera frame (the last one drawn, once the run ended)
    tab = app.agent
    prediction, target = app.controller.agent.prediction()
    time.sleep(0.5)  # the refresh that showed the verdict draws the last image right after; then it is on its way
    expected = overlay(tab.frame, prediction, target)
    np.testing.assert_array_equal(tab.image.image, expected)
    heated = np.any(heat_overlay(tab.frame, prediction.heatmap) != tab.frame, axis=-1)
    u, v = prediction.pixel.astype(int)
    assert heated.sum() > 20 and heated[v - 1:v + 2, u - 1:u + 2].all(), "the heatmap is drawn around its argmax"
    shown = _pixels(page.locator("img:visible").last.screenshot())[:200, :200]
    assert np.abs(shown - expected).mean() < 12, "the browser shows the drawn image"
    shot(page, "agent", tmp_path)
    page.close()
