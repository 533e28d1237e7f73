"""The app in a real browser: headless Chromium driven by Playwright (Debian's chromium).

Move the TCP target with the gizmo, close the gripper, record ~3 s, stop, open the recording in
the Recordings tab, save an annotation; then check the SQLite row and the MCAP file.
Set HULC2_SCREENSHOTS=docs/images to refresh the README's screenshots.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np
import pytest
from helpers import free_port, wait_for
from helpers.browser import served_app, shot
from helpers.policy_data import tiny_policy

from hulc2_app.record.summary import inspect
from hulc2_app.sim.rotations import quat_to_mat
from hulc2_app.ui.app import App, ServeConfig


def pixel(camera, point: np.ndarray, box: dict) -> tuple[float, float]:
    """Where a world point appears on the canvas, from the client's camera (OpenCV convention)."""
    rot = quat_to_mat(np.asarray(camera.wxyz))
    x, y, z = rot.T @ (np.asarray(point) - np.asarray(camera.position))
    f = (box["height"] / 2) / np.tan(camera.fov / 2)
    return box["x"] + box["width"] / 2 + f * x / z, box["y"] + box["height"] / 2 + f * y / z


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    with served_app(tmp_path_factory.mktemp("ui-recordings")) as app:
        yield app


def test_teleop_record_and_annotate_in_a_real_browser(app, browser, tmp_path):
    # A page that knows only the address gets the refusal, not the app.
    address = app.url.split("?")[0]
    refused = browser.new_page()
    assert refused.goto(address).status == 401
    refused.get_by_text("Open the URL that hulc2-app printed, with its ?token=").wait_for(timeout=10000)
    assert refused.get_by_role("button").count() == 0 and not app.server.get_clients()
    refused.close()

    context = browser.new_context(viewport={"width": 960, "height": 600})
    page = context.new_page()
    page.goto(app.url)
    page.get_by_role("button", name="Close gripper").wait_for(timeout=60000)
    client = wait_for(lambda: next(iter(app.server.get_clients().values()), None), what="a connected client")
    wait_for(lambda: client.camera._state.update_timestamp != 0.0, what="the client camera")
    time.sleep(1.0)
    box = page.locator("canvas").first.bounding_box()

    # Drag the gizmo's x arrow: the teleop goal and then the robot follow.
    goal0 = app.controller.teleop.goal_pose()[0]
    tcp0 = app.controller.teleop.tcp_pose()[0]
    grab = pixel(client.camera, goal0 + [0.13, 0, 0], box)
    drop = pixel(client.camera, goal0 + [0.23, 0, 0], box)
    page.mouse.move(*grab)
    page.mouse.down()
    page.mouse.move(*drop, steps=12)
    page.mouse.up()
    wait_for(lambda: app.controller.teleop.goal_pose()[0][0] - goal0[0] > 0.04, what="the gizmo to move the goal")
    wait_for(lambda: app.controller.teleop.tcp_pose()[0][0] - tcp0[0] > 0.03, what="the robot to follow")
    shot(page, "teleop", tmp_path)

    page.get_by_role("button", name="Close gripper").click()
    wait_for(lambda: app.controller.teleop.loop.gripper < 0, what="the gripper command")
    page.get_by_role("button", name="Open gripper").wait_for()

    page.get_by_role("button", name="Start recording").click()
    wait_for(lambda: app.controller.teleop.recording, what="recording to start")
    started = time.time()
    time.sleep(3.0)
    page.get_by_role("button", name="Stop recording").click()
    files = wait_for(lambda: list(Path(app.config.recordings).glob("*.mcap")), what="the finished recording")
    elapsed = time.time() - started
    summary = inspect(files[0], verify=True)
    # 15 frames a second of recording (a slow software-rendered browser may stretch the 3 s).
    assert not summary.damaged and 40 <= summary.frames <= 15 * elapsed + 5, (summary.frames, elapsed)
    assert summary.metadata["source"] == "teleop"

    page.get_by_role("tab", name="Recordings").click()
    page.get_by_text("annotated windows").wait_for(timeout=30000)
    # viser's label is not tied to its input: take the input in the label's row.
    instruction = page.locator("label:text-is('Instruction')").locator("xpath=ancestor::div[.//input][1]//input")
    instruction.fill("close the gripper while moving forward")
    instruction.press("Enter")
    wait_for(lambda: app.recordings.editor.text.value == "close the gripper while moving forward", what="the text field")
    page.get_by_role("button", name="Save annotation").click()
    # Motion only: the oracle sees no task in the window, so the save waits for a confirmation.
    page.get_by_text("The oracle sees no task done").wait_for(timeout=10000)
    assert not app.controller.store.windows()
    page.get_by_role("button", name="Save anyway").click()
    rows = wait_for(lambda: app.controller.store.windows(), what="the annotation row")
    assert len(rows) == 1
    row = rows[0]
    assert row.recording_id == summary.recording_id and row.text == "close the gripper while moving forward"
    assert 0 <= row.start_frame < row.end_frame < summary.frames and row.source == "human"
    page.get_by_text("Annotation saved").wait_for(timeout=10000)
    shot(page, "recordings", tmp_path)

    # Bad input: a notification, no crash, nothing stored.
    instruction.fill("   ")
    instruction.press("Enter")
    wait_for(lambda: app.recordings.editor.text.value.strip() == "", what="the emptied text field")
    page.get_by_role("button", name="Save annotation").click()
    page.get_by_text("the instruction is empty").wait_for(timeout=10000)
    assert len(app.controller.store.windows()) == 1

    # A second tab sees the robot move too; the cookie the first load set lets it in without the token.
    second = context.new_page()
    second.goto(address)
    second.get_by_role("button", name="Start recording").wait_for(timeout=60000)
    wait_for(lambda: len(app.server.get_clients()) == 2, what="two clients")
    time.sleep(1.5)
    canvases = [p.locator("canvas").first for p in (page, second)]
    before = [_pixels(c.screenshot()) for c in canvases]
    goal, wxyz = app.controller.teleop.goal_pose()
    tcp = app.controller.teleop.tcp_pose()[0]
    app.controller.teleop.set_target(goal + [-0.12, 0.15, 0.08], wxyz)
    wait_for(lambda: np.linalg.norm(app.controller.teleop.tcp_pose()[0] - tcp) > 0.15, what="the robot to move")
    time.sleep(1.5)
    for canvas, old in zip(canvases, before, strict=True):
        changed = np.mean(np.any(np.abs(_pixels(canvas.screenshot()) - old) > 30, axis=-1))
        assert changed > 0.005, "a browser did not see the robot move"
    context.close()


def _pixels(png: bytes) -> np.ndarray:
    from io import BytesIO

    from PIL import Image

    return np.asarray(Image.open(BytesIO(png)).convert("RGB")).astype(int)


@pytest.fixture(scope="module")
def training_app(recorded, tmp_path_factory):
    """An app on a copy of the labelled recording, with no models yet."""
    import shutil

    folder = tmp_path_factory.mktemp("ui-train")
    shutil.copytree(recorded[0], folder / "recordings")
    shutil.copytree(Path(__file__).parents[1] / "models" / "demo-affordance", folder / "models" / "demo-affordance")
    app = App(ServeConfig(port=free_port(), recordings=str(folder / "recordings"), models=str(folder / "models"),
                          view_meshes=os.environ.get("HULC2_VIEW_MESHES", "low")))
    yield app
    app.close()


def _field(page, label: str):
    """The input in the row of a viser label (the label is not tied to its input)."""
    return page.locator(f"label:text-is('{label}')").locator("xpath=ancestor::div[.//input][1]//input")


def _choose(page, label: str, option: str) -> None:
    page.get_by_role("combobox", name=label).click()
    page.get_by_role("option", name=option, exact=True).click()


def test_train_from_the_train_tab_then_see_a_heatmap(training_app, browser, tmp_path):
    app = training_app
    page = browser.new_page(viewport={"width": 960, "height": 900})
    page.goto(app.url)
    page.get_by_role("tab", name="Train").wait_for(timeout=60000)
    page.get_by_role("tab", name="Train").click()
    page.get_by_text("annotated windows").wait_for(timeout=30000)
    for label, value in (("Run name", "tiny"), ("Epochs", "2"), ("Minutes (0: no limit)", "0")):
        _field(page, label).fill(value)
        _field(page, label).press("Enter")
    _choose(page, "Image size", "64")
    _choose(page, "Width", "8")
    form = app.train.inputs
    wait_for(lambda: (form["epochs"].value, form["minutes"].value, form["image_size"].value, form["width"].value)
             == (2, 0, "64", "8"), what="the form values")
    form["val_fraction"].value = 0.45  # the one small recording needs a larger validation share than 0.2
    page.get_by_role("button", name="Start training").click()
    job = wait_for(lambda: app.controller.models.job, what="the job to start")
    page.get_by_text("Finished", exact=True).wait_for(timeout=300000)
    assert job.state == "done" and job.progress == 1.0 and len(job.evals) == 2
    wait_for(lambda: page.get_by_role("progressbar").evaluate_all(
        "bars => bars.some(b => b.getAttribute('aria-valuenow') === '100' && b.offsetParent !== null)"),
        what="the progress bar at 100%")
    plots = page.locator(".uplot:visible canvas")
    assert plots.count() >= 2, "the loss and metric plots"
    for index, (stroke, what) in enumerate((((214, 51, 108), "loss"), ((28, 126, 214), "validation px"))):
        drawn = _pixels(plots.nth(index).screenshot()).astype(int)
        assert (np.abs(drawn - stroke).sum(axis=-1) < 60).sum() > 20, f"no {what} curve drawn"
    page.get_by_text("epoch 2:").first.wait_for(timeout=10000)
    shot(page, "train", tmp_path)

    # The new run validates worse than the demo checkpoint: it does not take over until chosen.
    assert app.controller.models.active_run().name == "demo-affordance"
    page.get_by_role("tab", name="Affordance").click()
    page.get_by_role("button", name="Predict").click()
    page.get_by_text("on the live camera").wait_for(timeout=60000)
    wait_for(lambda: app.affordance.view is not None and app.affordance.view.run.name == "demo-affordance",
             what="a prediction by the demo")
    page.locator("code:visible", has_text="demo-affordance").first.wait_for(timeout=30000)
    shot(page, "affordance", tmp_path)

    # Choose the new run in the Train tab; the Affordance tab then predicts with it.
    page.get_by_role("tab", name="Train").click()
    page.get_by_role("combobox", name="Run").click()
    page.get_by_role("option").filter(has_text="tiny").click()
    page.get_by_role("button", name="Use for predictions").click()
    wait_for(lambda: app.controller.models.active_run().name == "tiny", what="the new run to become active")
    page.get_by_role("tab", name="Affordance").click()
    page.get_by_role("button", name="Predict").click()
    wait_for(lambda: app.affordance.view.run.name == "tiny", what="a prediction by the new run")
    view = app.affordance.view
    assert view.prediction.heatmap.shape == (200, 200)
    page.get_by_text("±").first.wait_for(timeout=10000)
    picture = _pixels(page.locator("img:visible").last.screenshot())
    assert picture.std() > 10, "the heatmap image is blank"
    page.close()


def test_the_train_tab_shows_the_policy_form_and_chooses_the_agents_policy(training_app, browser, tmp_path):
    app = training_app
    models = app.controller.models
    tiny_policy(models.models_dir / "tiny-policy")
    models.set_active_run("demo-affordance")  # a choice of the other kind, which must survive
    page = browser.new_page(viewport={"width": 960, "height": 900})
    page.goto(app.url)
    page.get_by_role("tab", name="Train").wait_for(timeout=60000)
    page.get_by_role("tab", name="Train").click()
    page.get_by_text("annotated windows").wait_for(timeout=30000)
    page.get_by_role("combobox", name="Image size").wait_for(timeout=10000)

    _choose(page, "Model", "policy")
    observation = page.get_by_role("combobox", name="Observation")
    observation.wait_for(timeout=10000)
    assert observation.input_value() == "vision", "the policy's own default"
    wait_for(lambda: _field(page, "Minutes (0: no limit)").input_value() == "60", what="the policy's 60 minutes")
    assert page.get_by_role("combobox", name="Image size").count() == 0, "the affordance settings are gone"
    assert app.train.name.hint == "empty: policy-<date-time>"
    page.get_by_role("button", name="Use for the agent").wait_for(timeout=10000)
    page.locator("td", has_text="tiny-policy").first.wait_for(timeout=10000)
    page.get_by_role("combobox", name="Run").click()
    option = page.get_by_role("option").filter(has_text="tiny-policy")
    assert "nats" in option.inner_text() and "% gripper" in option.inner_text()
    assert page.get_by_role("option").filter(has_text="demo-affordance").count() == 0, "policies only"
    option.click()
    page.get_by_role("button", name="Use for the agent").click()
    active = models.models_dir / "active.json"
    wait_for(lambda: json.loads(active.read_text()).get("policy") == "tiny-policy", what="the policy to be chosen")
    assert json.loads(active.read_text()) == {"affordance": "demo-affordance", "policy": "tiny-policy"}
    assert models.active_run("policy").name == "tiny-policy"
    page.locator("tr", has_text="tiny-policy").locator("strong", has_text="active").wait_for(timeout=10000)
    shot(page, "train-policy", tmp_path)

    _choose(page, "Model", "affordance")
    page.get_by_role("combobox", name="Image size").wait_for(timeout=10000)
    assert page.get_by_role("combobox", name="Observation").count() == 0
    page.get_by_role("button", name="Use for predictions").wait_for(timeout=10000)
    page.locator("td", has_text="demo-affordance").first.wait_for(timeout=10000)
    assert page.locator("td", has_text="tiny-policy").count() == 0
    page.close()
