"""What the browser shows, read as a user reads it: figures with their precision, words in the singular for one,
marks drawn without an emoji font, text that wraps instead of being cut, a plot of one point that says something.

The pure text functions are checked directly; the page in headless Chromium (Debian's chromium, as in
test_browser.py).
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import sys
import unicodedata
from pathlib import Path

import numpy as np
import pytest
from helpers import free_port, wait_for

from hulc2_app.affordance.predict import Prediction
from hulc2_app.annotate.store import AnnotationStore
from hulc2_app.config import FOLDERS
from hulc2_app.record.reader import Recording
from hulc2_app.record.session import EnvRecording
from hulc2_app.ui.affordance_tab import result_text
from hulc2_app.ui.agent_tab import chain_table, status_text
from hulc2_app.ui.app import App, ServeConfig
from hulc2_app.ui.controller import AffordanceView
from hulc2_app.ui.teleop_tab import pose_readout, status_line
from hulc2_app.ui.train_job import TrainingJob, TrainOptions
from hulc2_app.ui.train_tab import log_html, plot_scales

ROOT = Path(__file__).parents[1]
UI = ROOT / "hulc2_app" / "ui"
DOT = ".status-dot"


def _emoji(text: str) -> list[str]:
    """The characters that only an emoji font draws (pictographs, dingbats, symbols with an emoji presentation)."""
    return [c for c in text if ord(c) >= 0x1F000 or 0x2300 <= ord(c) <= 0x23FF or 0x2600 <= ord(c) <= 0x27BF
            or ord(c) == 0xFE0F]


# ---------------------------------------------------------------- text, without a browser
def test_no_emoji_anywhere_in_the_ui():
    found = {p.name: [unicodedata.name(c, hex(ord(c))) for c in _emoji(p.read_text())] for p in UI.glob("*.py")}
    assert not {k: v for k, v in found.items() if v}, found


def _agent_status(**changes) -> dict:
    status = {"loading": None, "load_error": None, "instruction": "lift the red block", "phase": "policy",
              "judged": {"task": "lift_red_block_table"}, "steps": 1, "budget": 180, "approach_steps": 1,
              "run_kind": "hulc2", "verdict": None, "chain": [], "running": True, "seed": None, "completed": 0,
              "prediction": {"pixel": [100.0, 90.0], "depth": 1.216, "sigma": 0.0004, "distance_px": 30.0},
              "recording": {"frames": 1, "saved": None, "failure": None}}
    return {**status, **changes}


def test_the_tcp_readout_never_says_minus_zero():
    from hulc2_app.sim.rotations import top_down

    text = pose_readout(np.array([0.562, -0.0004, 0.403]), top_down(-0.001), 0.08)
    assert "x 56.2 · y 0.0 · z 40.3 cm · yaw 0° · gripper 8.0 cm" in text and "-0" not in text
    assert "y -1.5" in pose_readout(np.array([0.5, -0.015, 0.4]), top_down(0.0), 0.0)


def test_a_small_sigma_keeps_its_digit_and_one_of_a_thing_is_singular():
    text = status_text(_agent_status())
    assert "depth 121.6 ± 0.04 cm" in text and "± 0.0 cm" not in text
    assert "1 approach step " in text and "1 frame" in text and "1 frames" not in text
    line = status_line({"sim_hz": 15.0, "step_ms": 3.0, "render_ms": 20.0, "recording": True, "frames": 1,
                        "seconds": 0.1, "megabytes": 0.01, "slow": None})
    assert "**REC** 1 frame ·" in line and DOT[1:] in line and not _emoji(line)
    table = chain_table([{"instruction": "open the drawer", "result": r, "steps": 3, "approach_steps": 0}
                         for r in ("success", "budget")])
    assert "success" in table and "out of steps" in table and table.count(DOT[1:]) == 2 and not _emoji(table)


def test_a_nearly_flat_heatmap_is_flagged_in_the_affordance_and_agent_tabs():
    """A model that learnt nothing puts its peak on one arbitrary pixel at a fraction of a percent: said, not
    shown as if it meant something."""
    flat = Prediction(np.full((200, 200), 1 / 200**2), np.array([10.0, 20.0]), 1.2, 0.01, np.zeros(3))
    peaked = np.full((200, 200), 0.5 / 200**2)
    peaked[20, 10] += 0.5
    sharp = Prediction(peaked, np.array([10.0, 20.0]), 1.2, 0.01, np.zeros(3))
    assert sharp.flat_warning() is None and "nearly flat (peak 0.003%)" in flat.flat_warning()
    run = type("Run", (), {"name": "broken"})()
    text = result_text(AffordanceView(flat, np.zeros((200, 200, 3), np.uint8), run, "open the drawer", None, None))
    assert "**Warning:** the heatmap is nearly flat" in text and "Train tab" in text
    assert "Warning" not in result_text(AffordanceView(sharp, np.zeros((200, 200, 3), np.uint8), run, "x", None, None))
    status = _agent_status(prediction={**_agent_status()["prediction"], "warning": flat.flat_warning()})
    assert "**Warning:** the heatmap is nearly flat" in status_text(status)
    assert "Warning" not in status_text(_agent_status())


def test_the_log_wraps_and_a_single_point_gets_a_range_around_it():
    html = log_html(["epoch 1: <train loss> " + "x" * 300])
    assert "pre-wrap" in html and "&lt;train loss&gt;" in html and "<train" not in html
    one = plot_scales([1.0], {"px": [5.0], "cm": [0.0]})
    assert one["x"]["range"][0] < 1.0 < one["x"]["range"][1]
    assert one["px"]["range"][0] < 5.0 < one["px"]["range"][1] and one["px"]["range"][1] - one["px"]["range"][0] < 5
    assert one["cm"]["range"][0] < 0.0 < one["cm"]["range"][1]
    many = plot_scales([1.0, 2.0], {"px": [5.0, 4.0]})
    assert many["x"]["range"][0] < 1.0 and 2.0 < many["x"]["range"][1]
    assert many["px"]["range"][0] < 4.0 and 5.0 < many["px"]["range"][1]
    assert plot_scales([], {"px": []})["px"] == {"auto": True}


# ---------------------------------------------------------------- the page
@pytest.fixture(scope="module")
def display_app(render_env, tmp_path_factory):
    """An app on a one-second recording with one annotation, and the demo affordance model in its models/."""
    folder = tmp_path_factory.mktemp("display")
    recordings = folder / "recordings"
    session = EnvRecording(render_env, recordings, source="scripted")
    session.start(render_env.reset(seed=1))
    action = np.zeros(7)
    action[6] = 1.0
    for _ in range(15):
        obs, info = render_env.step(action)
        session.step(action, obs, info)
    path = session.close()
    store = AnnotationStore(FOLDERS.database_path(recordings))
    with Recording(path) as rec:
        store.register_recording(rec.recording_id, path, len(rec), rec.control_hz)
        store.add(rec.recording_id, 2, 12, "open the drawer", source="human")
    shutil.copytree(ROOT / "models" / "demo-affordance", folder / "models" / "demo-affordance")
    app = App(ServeConfig(port=free_port(), recordings=str(recordings), models=str(folder / "models"),
                          view_meshes="low"))
    yield app
    app.close()


@pytest.fixture(scope="module")
def page(display_app, browser):
    page = browser.new_page(viewport={"width": 960, "height": 900})
    page.goto(display_app.url)
    page.get_by_role("tab", name="Train").wait_for(timeout=60000)
    yield page
    page.close()


@dataclasses.dataclass(frozen=True)
class _Replay(TrainOptions):
    """A finished run's progress lines played back by a child process, as `train affordance --json` prints them."""

    lines: tuple[str, ...] = ()

    def argv(self) -> list[str]:
        code = "import sys; sys.stderr.write(sys.argv[1]); print('{}')"
        return [sys.executable, "-c", code, "".join(line + "\n" for line in self.lines)]


def test_the_train_tab_wraps_its_log_and_plots_one_validation_sensibly(display_app, page):
    app = display_app
    first = json.loads((ROOT / "models" / "demo-affordance" / "metrics.jsonl").read_text().splitlines()[0])
    long_line = "warning: " + " ".join(["the validation split holds few windows of this task"] * 4) + " END"
    events = [json.dumps({"event": "step", "step": s, "total": 531, "epoch": 1, "loss": 1.0 / s, "elapsed_s": s,
                          "progress": s / 531}) for s in range(10, 531, 10)]
    job = TrainingJob(_Replay(app.config.recordings, str(Path(app.config.models) / "replayed"),
                              lines=(*events[:10], long_line, json.dumps({"event": "eval", **first}), *events[10:])),
                      on_change=app.train._on_job)
    assert job.wait(30) == "done" and len(job.evals) == 1
    page.get_by_role("tab", name="Train").click()
    page.get_by_text("Finished", exact=True).wait_for(timeout=30000)

    log = page.locator("pre", has_text="END").first
    log.wait_for(timeout=10000)
    width = log.evaluate("e => [e.scrollWidth, e.clientWidth]")
    assert width[0] <= width[1] + 1, f"the log line is cut off: {width}"

    charts = wait_for(lambda: page.evaluate(
        "() => Object.values(window.__viserTestpoints?.uplots ?? {}).map(({chart}) => ({"
        "labels: chart.series.map(s => s.label), top: chart.bbox.top,"
        "scales: Object.fromEntries(Object.entries(chart.scales).map(([k, s]) => [k, [s.min, s.max]]))}))"),
        what="the plots")
    metric = next(c for c in charts if any("pixel error" in str(label) for label in c["labels"]))
    x_low, x_high = metric["scales"]["x"]
    assert x_low < first["epoch"] < x_high and x_high - x_low <= 4, metric
    for unit, value in (("px", first["val_pixel_error"]), ("cm", 100 * first["val_depth_error_m"])):
        low, high = metric["scales"][unit]
        assert low < value < high and high - low <= 0.25 * value, f"the lone {unit} point is lost in its axis: {metric}"
    assert metric["top"] > 0, "the top tick label is drawn half outside the plot"


def test_the_page_words_counts_depths_and_frames_and_draws_its_marks(display_app, page):
    app = display_app
    page.get_by_role("tab", name="Recordings").click()
    app.recordings.select_newest()
    page.get_by_text("15 frames · 1.0 s · 1 annotated window ·").wait_for(timeout=30000)
    assert page.get_by_text("1 annotated windows").count() == 0, "the Train tab's data line too"

    # a prediction's depth keeps its sigma's digit; a recorded frame is "frame N", not "the frame N"
    page.get_by_role("tab", name="Affordance").click()
    heatmap = np.full((200, 200), 1 / 200**2)
    prediction = Prediction(heatmap, np.array([120.0, 90.0]), 1.216, 0.0004, np.array([0.4, 0.1, 0.02]))
    view = AffordanceView(prediction, app.controller.teleop.loop.obs["rgb_static"],
                          app.controller.models.active_run(), "lift the red block", None, None)
    app.affordance.show(view)
    page.get_by_text("lift the red block on the live camera · model demo-affordance").wait_for(timeout=10000)
    page.get_by_text("depth 121.6 ± 0.04 cm").wait_for(timeout=10000)
    assert "on frame 2818 · model" in result_text(dataclasses.replace(view, frame=2818))

    # the record mark is a drawn red dot, not an emoji a browser without an emoji font shows as a box
    page.get_by_role("tab", name="Teleop").click()
    app.controller.teleop.start_recording()
    try:
        page.get_by_text("REC").first.wait_for(timeout=30000)
        mark = page.locator(DOT).first
        box, colour = mark.bounding_box(), mark.evaluate("e => getComputedStyle(e).backgroundColor")
        assert box["width"] >= 5 and box["height"] >= 5 and colour == "rgb(224, 49, 49)", (box, colour)
        assert not _emoji(page.locator("body").inner_text())
    finally:
        app.controller.teleop.stop_recording()
