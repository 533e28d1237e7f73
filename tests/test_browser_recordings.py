"""Reviewing and annotating a recording in a real browser (headless Chromium, as in test_browser.py): the timeline
with its marks, playback, the recorded scene in the 3D view, the window's numbers, contradictory annotations
confirmed before they are stored, and views that follow the store.

One app on one short scripted recording (lift the red block, then press the red button, with their task events as
`collect` writes them), and a few frames recorded as another scene version would have them.
"""

from __future__ import annotations

import os
import time
from io import BytesIO
from pathlib import Path

import numpy as np
import pytest
from helpers import free_port, wait_for

from hulc2_app.annotate.store import AnnotationStore
from hulc2_app.config import FOLDERS
from hulc2_app.record.reader import Recording
from hulc2_app.record.session import EnvRecording
from hulc2_app.tasks.catalog import get_task
from hulc2_app.tasks.expert import run_task
from hulc2_app.tasks.start_states import sample_start
from hulc2_app.ui import timeline
from hulc2_app.ui.app import App, ServeConfig
from hulc2_app.ui.images import GREEN

TASKS = ("lift_red_block_table", "turn_on_red_light")


def _record(env, folder: Path) -> list[tuple[str, int, int]]:
    """The scripted recording (its task spans) and the other scene version's few frames."""
    lift = get_task(TASKS[0])
    scene = sample_start(lift, np.random.default_rng(3))
    scene.lights["red"] = False
    session = EnvRecording(env, folder, source="scripted", name="b-tasks")
    session.start(env.reset(scene=scene))
    spans = []
    for name in TASKS:
        start = session.recorder.frames
        result = run_task(env, get_task(name), on_step=session.step, finish=True)
        assert result.success
        end = session.recorder.frames - 1
        session.recorder.event("task", task=name, start_frame=start, end_frame=end, success=True)
        spans.append((name, start, end))
    session.close()

    # A scene with more joints or userdata records longer state vectors: these are 3 numbers short.
    old = EnvRecording(env, folder, source="scripted", name="a-old-scene")
    short = lambda obs: {**obs, "state": obs["state"][:-3]}  # noqa: E731
    old.start(short(env.reset(seed=1)))
    for _ in range(8):
        obs, info = env.step(np.r_[np.zeros(6), 1.0])
        old.step(info.rel, short(obs), info)
    old.close()
    return spans


@pytest.fixture(scope="module")
def setup(render_env, browser, tmp_path_factory):
    folder = tmp_path_factory.mktemp("review")
    spans = _record(render_env, folder)
    app = App(ServeConfig(port=free_port(), recordings=str(folder), view_meshes=os.environ.get("HULC2_VIEW_MESHES", "low")))
    page = browser.new_page(viewport={"width": 960, "height": 640})
    page.goto(app.url)
    page.get_by_role("tab", name="Recordings").wait_for(timeout=60000)
    page.get_by_role("tab", name="Recordings").click()
    _choose(page, "Recording", "b-tasks")
    page.get_by_text("annotated windows").wait_for(timeout=30000)
    yield app, page, spans
    page.close()
    app.close()


def _choose(page, label: str, starts: str) -> None:
    page.get_by_role("combobox", name=label).click()
    page.get_by_role("option").filter(has_text=starts).first.click()


def _field(page, label: str):
    """The input in the row of a viser label (the label is not tied to its input)."""
    return page.locator(f"label:text-is('{label}')").locator("xpath=ancestor::div[.//input][1]//input")


def _image(page, label: str) -> np.ndarray:
    """The pixels of a viser image element as the browser draws it."""
    from PIL import Image

    img = page.locator(f"p:text-is('{label}')").locator("xpath=following-sibling::div[1]//img")
    return np.asarray(Image.open(BytesIO(img.screenshot())).convert("RGB")).astype(int)


def _row_of(drawn: np.ndarray, row: str) -> np.ndarray:
    """The middle pixel row of a timeline row in the strip as the browser scaled it."""
    return drawn[int(drawn.shape[0] * np.mean(timeline._ROWS[row]) / timeline.HEIGHT)]


def _near(pixels: np.ndarray, color: str, tol: int = 40) -> np.ndarray:
    return np.abs(pixels - timeline.rgb(color).astype(int)).sum(axis=-1) < tol


def _wait_label(page, text: str) -> None:
    """Until the Recording dropdown's shown choice (its input's value) says text."""
    from playwright.sync_api import TimeoutError as PlaywrightTimeout

    def shown() -> bool:
        try:
            return text in page.get_by_role("combobox", name="Recording").input_value(timeout=1000)
        except PlaywrightTimeout:  # re-rendered just then: look again
            return False

    wait_for(shown, timeout=15, what=f"the recording's label to say {text!r}")


def _hotkey(page, key: str) -> None:
    """A key pressed with no input focused (viser ignores hotkeys typed into a field)."""
    page.evaluate("document.activeElement && document.activeElement.blur()")
    page.keyboard.press(key)


def _live_qpos(app) -> np.ndarray:
    return app.controller.teleop.loop.call(lambda env: env.data.qpos.copy())


def test_the_timeline_shows_the_tasks_and_a_zoomed_window(setup):
    app, page, spans = setup
    tab = app.recordings
    n = len(app.controller.recordings.opened)
    name, start, end = spans[1]
    strip = tab.review.timeline.image
    column = timeline.frame_column((start + end) // 2, 0, n)
    top, bottom = timeline._ROWS["tasks"]
    assert (strip[top:bottom, column] == timeline.rgb(GREEN)).all(), "the second task's span in the task row"
    # In the browser: the strip is drawn, with green over about the share of the frames the tasks took.
    drawn = _image(page, "timeline")
    green = _near(_row_of(drawn, "tasks"), GREEN).mean()
    share = sum(e - s + 1 for _, s, e in spans) / n
    assert abs(green - share) < 0.1, (green, share)
    page.get_by_text("gripper closed").wait_for(timeout=5000)

    # A 16-frame window is under a quarter of the recording: the zoomed strip shows it over most of its width.
    assert not tab.review.zoom.visible, "the default 48 frames are no short window here"
    tab.editor.window.value = (40, 55)
    zoomed = _image(page, "window, frames 36-59")
    assert _near(_row_of(zoomed, "window"), timeline.SELECTED).mean() > 0.5


def test_scrubbing_shows_the_recorded_scene_and_leaves_the_live_sim_alone(setup):
    app, page, spans = setup
    tab, view = app.recordings, app.view
    live_before = _live_qpos(app)
    assert not view.reviewing and not tab.review.in_3d.value
    slider = page.locator(".mantine-Slider-root:visible").first
    box = slider.bounding_box()
    page.mouse.click(box["x"] + box["width"] * 0.3, box["y"] + box["height"] / 2)  # the user scrubs
    wait_for(lambda: tab.review.frame.value > 0 and view.reviewing, what="the review to start")
    frame = int(tab.review.frame.value)
    state = app.controller.recordings.frame(frame, images=False)
    wait_for(lambda: np.allclose(tab.review._viewer.data.qpos, _qpos_of(app, state["state"])), what="the viewer copy")
    shown = lambda: view.scene._last_body_xpos[0]  # noqa: E731 - what the server streams to the browsers
    assert np.allclose(shown(), tab.review._viewer.data.xpos)
    live_xpos = app.controller.teleop.loop.call(lambda env: env.data.xpos.copy())
    assert np.abs(shown() - live_xpos).max() > 0.02, "the recorded robot and block, not the live ones"
    block = app.controller.env.model.body("block_red").id
    assert np.allclose(shown()[block], state["scene_obs"][8:11], atol=1e-6), "the red block where it was recorded"
    time.sleep(0.5)  # the sim kept stepping: its updates do not overwrite the review
    assert np.allclose(shown(), tab.review._viewer.data.xpos)
    assert np.allclose(_live_qpos(app), live_before, atol=1e-3), "the live sim untouched"

    # Off: the live scene again.
    page.get_by_text("Show recording in 3D view").click()
    wait_for(lambda: not view.reviewing, what="the live view")
    live_xpos = app.controller.teleop.loop.call(lambda env: env.data.xpos.copy())
    wait_for(lambda: np.allclose(shown(), live_xpos, atol=1e-3), what="the live poses in the 3D view")


def _qpos_of(app, state: np.ndarray) -> np.ndarray:
    import mujoco

    from hulc2_app.sim.env import STATE_SPEC

    model = app.controller.env.model
    data = mujoco.MjData(model)
    mujoco.mj_setState(model, data, state, STATE_SPEC)
    return data.qpos.copy()


def test_play_runs_at_the_recordings_rate_and_pause_stops(setup):
    app, page, _ = setup
    tab = app.recordings
    tab.review.frame.value = 0
    page.get_by_text("Show recording in 3D view").click()  # turned off above: the user's choice holds until now
    wait_for(lambda: app.view.reviewing, what="the review")
    page.get_by_role("button", name="Play").click()
    wait_for(lambda: tab.review.playing, what="playback")
    page.get_by_role("button", name="Pause").wait_for(timeout=5000)
    first, started = int(tab.review.frame.value), time.perf_counter()
    time.sleep(2.0)
    rate = (int(tab.review.frame.value) - first) / (time.perf_counter() - started)
    shown = app.view.scene._last_body_xpos[0].copy()
    assert 12 < rate < 16.5, f"{rate:.1f} frames/s"
    frame = int(tab.review.frame.value)
    wait_for(lambda: int(tab.review.frame.value) > frame + 3, what="more frames")
    assert not np.allclose(app.view.scene._last_body_xpos[0], shown), "the 3D view follows the playback"
    _hotkey(page, "p")  # the hotkey pauses
    wait_for(lambda: not tab.review.playing, what="the pause")
    paused = int(tab.review.frame.value)
    time.sleep(0.5)
    assert int(tab.review.frame.value) == paused
    page.get_by_role("button", name="Play").wait_for(timeout=5000)
    tab.review.frame.value = tab.review.frame.max - 3
    tab.review.toggle_play(None)
    wait_for(lambda: not tab.review.playing, what="playback to stop at the end")
    assert tab.review.frame.value == tab.review.frame.max


def test_window_numbers_and_set_start_end_move_the_window(setup):
    app, page, _ = setup
    tab = app.recordings
    for label, value in (("Window end", "90"), ("Window start", "20")):
        _field(page, label).fill(value)
        _field(page, label).press("Enter")
    wait_for(lambda: tab.editor.window.value == (20, 90), what="the numbers to move the window")
    tab.editor.window.value = (30, 80)  # the slider moves the numbers
    wait_for(lambda: _field(page, "Window start").input_value() == "30", what="the start number to follow")
    assert tab.editor.start_input.value == 30 and tab.editor.end_input.value == 80
    tab.review.frame.value = 100
    page.get_by_role("button", name="Set end").click()
    wait_for(lambda: tab.editor.window.value == (30, 100), what="set end")
    tab.review.frame.value = 50
    _hotkey(page, "b")  # the hotkey for set start
    wait_for(lambda: tab.editor.window.value == (50, 100), what="set start by hotkey")
    tab.review.frame.value = 102
    _hotkey(page, "b")  # past the end: the end moves along
    wait_for(lambda: tab.editor.window.value == (102, 103), what="a start past the end")


def test_a_contradictory_annotation_is_stored_only_when_confirmed(setup):
    app, page, spans = setup
    tab, store = app.recordings, app.controller.store
    _, start, end = spans[0]  # the lift
    before = len(store.windows())
    tab.editor.window.value = (start, end)
    instruction = _field(page, "Instruction")
    instruction.fill("open the drawer")
    instruction.press("Enter")
    wait_for(lambda: tab.editor.text.value == "open the drawer", what="the text field")
    page.get_by_role("button", name="Save annotation").click()
    page.get_by_text("Not saved yet").wait_for(timeout=20000)
    page.get_by_text("reads as open_drawer").wait_for(timeout=5000)
    assert len(store.windows()) == before
    page.get_by_role("button", name="Save anyway").click()
    wait_for(lambda: len(store.windows()) == before + 1, what="the confirmed annotation")
    assert store.windows()[-1].text == "open the drawer"
    wait_for(lambda: not tab.editor.save_anyway.visible, what="the warning to go")
    # The list's count follows without "Refresh list".
    _wait_label(page, f"{before + 1} ann")

    # The same window with another instruction, in a stretch where the oracle sees the same lift: another clash.
    instruction.fill(get_task("lift_red_block_table").train[0])
    instruction.press("Enter")
    page.get_by_role("button", name="Save annotation").click()
    page.get_by_text("covers mostly the same frames").wait_for(timeout=10000)
    assert len(store.windows()) == before + 1
    instruction.fill("raise the red block")  # another text: the warning about the last one goes
    instruction.press("Enter")
    wait_for(lambda: not tab.editor.save_anyway.visible and not tab.editor.warning.visible, what="the stale warning to go")


def test_the_tab_follows_writes_from_elsewhere_and_a_new_recording_starts_clean(setup):
    app, page, spans = setup
    tab = app.recordings
    other = AnnotationStore(FOLDERS.database_path(Path(app.config.recordings)))  # as the command line opens it
    rec = app.controller.recordings.opened.recording_id
    _, start, end = spans[1]
    added = other.add(rec, start, end, "press the red button", source="human")
    wait_for(lambda: any(f"#{added.id} " in o for o in tab.editor.existing.options), timeout=10, what="the poll to see it")
    count = len(other.windows(rec))
    _wait_label(page, f"{count} ann")

    # Another recording: no text or suggestion carried over; its other scene version is said, not a crash.
    _field(page, "Instruction").fill("something for the last recording")
    _field(page, "Instruction").press("Enter")
    wait_for(lambda: tab.editor.text.value.startswith("something"), what="the text")
    _choose(page, "Recording", "a-old-scene")
    page.get_by_text("another scene version").first.wait_for(timeout=20000)
    assert tab.editor.text.value == "" and tab.editor.suggestion.content == ""
    assert not tab.review.in_3d.value and not app.view.reviewing
    with Recording(app.controller.recordings.opened.path) as recording:
        assert len(recording) == 8
    _hotkey(page, "k")  # scrubbing it shows frames, no 3D scene
    wait_for(lambda: tab.review.frame.value == 1, what="the next frame")
    assert not app.view.reviewing
