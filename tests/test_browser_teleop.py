"""The Teleop and Affordance tabs as a user drives them in headless Chromium (Debian's chromium, as in
test_browser.py): keyboard nudges of the teleop goal, the TCP pose readout, the hint after a click that missed the
gizmo, the enlarged heatmap, the overlay switch and two instructions side by side; and `serve --view-meshes low`.
"""

from __future__ import annotations

import base64
import re
import threading
from io import BytesIO
from pathlib import Path

import numpy as np
import pytest
from helpers import free_port, wait_for
from helpers.browser import served_app

from hulc2_app.cli import main
from hulc2_app.sim.rotations import quat_to_mat, yaw_of
from hulc2_app.sim.scene import GROUP_FULL_MESH, GROUP_LOW_POLY, GROUP_SHARED
from hulc2_app.ui.affordance_tab import ENLARGE, compared
from hulc2_app.ui.app import App
from hulc2_app.ui.teleop import NUDGE_STEPS
from hulc2_app.ui.teleop_tab import MISSED_GIZMO_HINT

ROOT = Path(__file__).parents[1]


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    with served_app(tmp_path_factory.mktemp("ui-teleop"), ("demo-affordance",)) as app:
        # The model and the sentence encoder load while the teleop tests run.
        warm = threading.Thread(target=app.controller.predict_affordance, args=("lift the red block",), daemon=True)
        warm.start()
        yield app
        warm.join()


@pytest.fixture(scope="module")
def page(app, browser):
    page = browser.new_page(viewport={"width": 900, "height": 640})
    page.goto(app.url)
    page.get_by_role("button", name="Close gripper").wait_for(timeout=60000)
    client = wait_for(lambda: next(iter(app.server.get_clients().values()), None), what="a connected client")
    wait_for(lambda: client.camera._state.update_timestamp != 0.0, what="the client camera")
    yield page
    page.close()


def _goal(app) -> tuple[np.ndarray, float]:
    pos, wxyz = app.controller.teleop.goal_pose()
    return pos, float(np.degrees(yaw_of(quat_to_mat(wxyz))))


def _choose(page, label: str, option: str) -> None:
    page.get_by_role("combobox", name=label).click()
    page.get_by_role("option", name=option, exact=True).click()


def test_a_click_that_misses_the_gizmo_gets_the_hint_once(app, page):
    box = page.locator("canvas").first.bounding_box()
    corner = (box["x"] + 60, box["y"] + box["height"] - 60)  # far from the gizmo (the top left has a notice)
    page.mouse.click(*corner)
    hint = page.get_by_text(MISSED_GIZMO_HINT)
    hint.wait_for(timeout=20000)
    page.mouse.click(*corner)
    page.wait_for_timeout(1500)
    assert hint.count() == 1, "the hint is shown once, not on every click"
    assert not app.teleop._hint_pending, "the scene click watch ends with the hint"


def test_nudge_keys_move_the_goal_and_the_gizmo_by_the_chosen_step(app, page):
    page.locator("body").click(position={"x": 5, "y": 5})  # the page has the keys, not a text field
    pos0, yaw0 = _goal(app)
    page.keyboard.press("x")
    metres, degrees = NUDGE_STEPS["normal"]
    wait_for(lambda: _goal(app)[0][0] - pos0[0] > metres / 2, what="the x nudge")
    pos1, yaw1 = _goal(app)
    assert np.allclose(pos1 - pos0, [metres, 0, 0], atol=1e-6) and abs(yaw1 - yaw0) < 1e-6
    wait_for(lambda: np.allclose(app.teleop.gizmo.position, pos1), what="the gizmo to move with the goal")

    _choose(page, "Nudge step", next(o for o in app.teleop.nudge_speed.options if o.startswith("fast")))
    wait_for(lambda: app.teleop.nudge_speed.value.startswith("fast"), what="the fast step")
    page.locator("body").click(position={"x": 5, "y": 5})
    metres, degrees = NUDGE_STEPS["fast"]
    page.keyboard.press("Shift+Z")
    wait_for(lambda: pos1[2] - _goal(app)[0][2] > metres / 2, what="the -z nudge")
    page.keyboard.press("t")
    wait_for(lambda: abs(_goal(app)[1] - yaw1) > degrees / 2, what="the yaw nudge")
    pos2, yaw2 = _goal(app)
    assert np.allclose(pos2 - pos1, [0, 0, -metres], atol=1e-6)
    assert abs((yaw2 - yaw1 + 180) % 360 - 180 - degrees) < 1e-3, (yaw1, yaw2)
    wait_for(lambda: np.allclose(quat_to_mat(np.asarray(app.teleop.gizmo.wxyz)),
                                 quat_to_mat(app.controller.teleop.goal_pose()[1])), what="the gizmo to turn with the goal")


def test_the_readout_shows_where_the_tcp_is(app, page):
    def readout() -> np.ndarray | None:
        text = page.locator("p", has_text="TCP x").first.inner_text()
        found = re.search(r"x (-?[\d.]+) · y (-?[\d.]+) · z (-?[\d.]+) cm · yaw (-?\d+)° · gripper ([\d.]+) cm", text)
        return None if found is None else np.array([float(v) for v in found.groups()])

    def matches() -> bool:  # the arm moves after the nudges: the readout follows within a few steps
        shown = readout()
        pos, rot = app.controller.teleop.tcp_pose()
        return shown is not None and np.allclose(shown[:3], 100 * pos, atol=0.3) and \
            abs(shown[3] - np.degrees(yaw_of(rot))) < 2
    wait_for(matches, timeout=30, what="the readout to show the TCP")
    width = app.controller.teleop.loop.obs["robot_obs"][6]
    assert abs(readout()[4] - 100 * width) < 0.2 and width > 0.05, "the open gripper's width"


def _image(locator) -> tuple[np.ndarray, int]:
    """A shown <img>'s pixels as decoded from its source, and its width on the page."""
    from PIL import Image

    data = locator.evaluate("""async img => {
        const blob = await (await fetch(img.src)).blob();
        return await new Promise(done => { const r = new FileReader(); r.onload = () => done(r.result); r.readAsDataURL(blob); });
    }""")
    image = Image.open(BytesIO(base64.b64decode(data.split(",", 1)[1])))
    return np.asarray(image.convert("RGB")).astype(int), locator.bounding_box()["width"]


def test_the_heatmap_is_large_can_be_left_off_and_compares_two_instructions(app, page):
    page.get_by_role("tab", name="Affordance").click()
    page.get_by_role("button", name="Predict").click()
    page.get_by_text("on the live camera · model").first.wait_for(timeout=90000)
    sidebar = page.locator("img:visible").last
    wait_for(lambda: _image(sidebar)[0].shape[1] >= 600, interval=0.5, what="the enlarged image")

    # viser's expand button opens the image in a modal at its own size
    sidebar.hover()
    page.get_by_role("button").filter(has=page.locator(".tabler-icon-maximize")).first.click()
    big = page.locator(".mantine-Modal-body img")
    big.wait_for(timeout=10000)
    pixels, shown = _image(big)
    assert shown >= 400 and pixels.shape[:2] == (600, 600), (shown, pixels.shape)
    page.keyboard.press("Escape")
    big.wait_for(state="hidden", timeout=10000)

    # overlay off: the camera image with the marks only (the demo's peaked heatmap colours the argmax's surroundings)
    views = app.affordance.views
    drawn = {on: compared(views, on).astype(int) for on in (True, False)}
    assert np.abs(drawn[True] - drawn[False]).max(axis=-1).astype(bool).sum() >= 9 * ENLARGE**2, "a heatmap to see"
    assert np.array_equal(_image(sidebar)[0], drawn[True]), "the overlay, pixel for pixel (PNG)"
    page.get_by_role("checkbox", name="Heatmap over the image").uncheck()
    wait_for(lambda: np.array_equal(_image(sidebar)[0], drawn[False]), interval=0.5, what="the image without the heatmap")
    camera = np.repeat(np.repeat(views[0].rgb.astype(int), ENLARGE, axis=0), ENLARGE, axis=1)
    away = np.ones(camera.shape[:2], bool)  # the camera image itself, away from the argmax's cross-hair
    u, v = (ENLARGE * views[0].prediction.pixel).astype(int)
    away[max(v - 21, 0):v + 22, :] = away[:, max(u - 21, 0):u + 22] = False
    assert np.array_equal(drawn[False][away], camera[away]) and not np.array_equal(drawn[False], camera)
    app.affordance.overlay.value = True  # as the user left it (saves a slow click on a loaded machine)

    compare = page.locator("label:text-is('Compare with')").locator("xpath=ancestor::div[.//input][1]//input")
    compare.fill("open the drawer")
    compare.press("Enter")
    wait_for(lambda: len(app.affordance.views) == 2, what="two predictions")
    first, second = app.affordance.views
    assert first.rgb is second.rgb, "one frame for both"
    assert np.abs(first.prediction.heatmap - second.prediction.heatmap).sum() > 0.5, "two different heatmaps"
    both = wait_for(lambda: (lambda image: [image] if image.shape[1] > 1200 else None)(_image(sidebar)[0]),
                    interval=0.5, what="the two heatmaps side by side")[0]
    assert np.array_equal(both, compared([first, second]))
    assert both.shape[0] > 600 and both[:600 - both.shape[0]].std() > 10, "captions above the images"
    left, right = both[-600:, :600], both[-600:, -600:]
    assert np.abs(left - right).max(axis=-1).astype(bool).sum() > 9 * ENLARGE**2, "the two panels differ"
    page.get_by_text("open the drawer on the live camera").wait_for(timeout=10000)


def test_serve_view_meshes_low_shows_the_low_poly_robot(monkeypatch, tmp_path):
    started: list[App] = []
    monkeypatch.setattr(App, "wait", lambda self: started.append(self))
    assert main(["serve", "--view-meshes", "low", "--headless", "--port", str(free_port()),
                 "--recordings", str(tmp_path / "recordings"), "--models", str(tmp_path / "models")]) == 0
    (served,) = started
    model = served.controller.env.model
    shown = served.view.scene.geom_groups_visible

    def triangles(groups: set[int]) -> int:
        return sum(int(model.mesh_facenum[model.geom_dataid[g]]) for g in range(model.ngeom)
                   if model.geom_type[g] == 7 and model.geom_group[g] in groups)  # 7: mjGEOM_MESH

    visible = {g for g in range(6) if shown[g]}
    assert visible == {GROUP_SHARED, GROUP_LOW_POLY}
    assert triangles(visible) * 10 < triangles({GROUP_SHARED, GROUP_FULL_MESH})
