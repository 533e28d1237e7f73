"""The whole loop's data side in the Train tab, in a real browser (headless Chromium, as in test_browser.py).

On a folder with one short scripted recording, no annotations and one damaged file: the data panel says what is
there; Auto-annotate and Extract labels run in the background with progress and fill the store and the labels
file, skipping the damaged file; a window saved by another process shows without a job; the runs table puts the
runs' kept figures side by side and says which is active and why.
"""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers import free_port
from helpers.browser import shot

from hulc2_app.annotate.store import AnnotationStore
from hulc2_app.config import FOLDERS
from hulc2_app.ui.app import App, ServeConfig
from hulc2_app.ui.data_jobs import DataJobs
from hulc2_app.ui.data_panel import DataSummary, data_markdown
from hulc2_app.ui.errors import UserError
from hulc2_app.wording import figure

ROOT = Path(__file__).parents[1]


# ---------------------------------------------------------------- without a browser
def test_the_panel_flags_tasks_without_or_with_few_labels():
    summary = DataSummary("recordings", 1, 1500, 100.0, (), {"lift_red_block_table": 3, "open_drawer": 2,
                                                            "turn_on_red_light": 1}, {"lift_red_block_table": 60,
                                                                                      "turn_on_red_light": 4}, 0)
    text = data_markdown(summary)
    assert "**Ready: 2 of 3 annotated tasks have labels**; missing: open\\_drawer" in text  # task names as text
    assert "few (under 30 frames): turn\\_on\\_red\\_light" in text
    assert "| open\\_drawer | 2 | 0 **none** |" in text and "| turn\\_on\\_red\\_light | 1 | 4 **few** |" in text
    assert "6 windows annotated, 40% of CALVIN's 1% of frames" in text  # 6 windows in 1500 frames: 0.4%


def test_a_second_data_job_is_refused_while_one_runs(tmp_path):
    jobs = DataJobs(tmp_path, AnnotationStore(tmp_path / "annotations.sqlite3"))
    try:
        first = jobs._spawn("Auto-annotate", [sys.executable, "-c", "import time; time.sleep(30)"])
        with pytest.raises(UserError, match="Auto-annotate is still running"):
            jobs.extract_labels()
        jobs._process.terminate()
        assert first.done.wait(10) and first.state == "failed"
        # the command's own check, reported as the job's error without the command line's prefix
        failing = jobs.auto_annotate(fraction=2.0)
        assert failing.done.wait(60) and failing.state == "failed"
        assert str(failing.error).startswith("Auto-annotate failed: the share of frames") and "(0, 1]" in str(failing.error)
    finally:
        jobs.close()


# ---------------------------------------------------------------- in the browser
@pytest.fixture(scope="module")
def data_app(recorded, tmp_path_factory):
    """An app on a copy of the short scripted recording without its annotations, a damaged file beside it, and
    a models folder with the demo affordance run, a worse copy of it and a broken run."""
    folder = tmp_path_factory.mktemp("train-data")
    recordings, models = folder / "recordings", folder / "models"
    recordings.mkdir()
    shutil.copy(recorded[2], recordings)
    (recordings / "broken.mcap").write_bytes(b"not an mcap file" * 64)
    demo = ROOT / "models" / "demo-affordance"
    shutil.copytree(demo, models / "demo-affordance")
    worse = shutil.copytree(demo, models / "worse-affordance")
    best = json.loads((demo / "metrics.json").read_text())
    (worse / "metrics.json").write_text(json.dumps({**best, "val_pixel_error": 4.5, "val_depth_error_m": 0.021,
                                                    "score": 1.26}))
    broken = shutil.copytree(demo, models / "broken-affordance")
    (broken / "model.pt").write_bytes(b"damaged")
    app = App(ServeConfig(port=free_port(), recordings=str(recordings), models=str(models), view_meshes="low"))
    yield app
    app.close()


@pytest.fixture(scope="module")
def page(data_app, browser):
    page = browser.new_page(viewport={"width": 960, "height": 1400})
    page.goto(data_app.url)
    page.get_by_role("tab", name="Train").wait_for(timeout=60000)
    page.get_by_role("tab", name="Train").click()
    yield page
    page.close()


def test_auto_annotate_and_extract_labels_from_the_train_tab(data_app, page, tmp_path):
    app = data_app
    store = app.controller.store
    panel = page.locator("div", has_text="Nothing to train on yet").last
    panel.wait_for(timeout=30000)
    page.get_by_text("1 recording ·").first.wait_for(timeout=10000)
    page.get_by_text("0 windows annotated, 0% of CALVIN").wait_for(timeout=10000)
    page.get_by_text("Not used (1): broken.mcap:").wait_for(timeout=10000)

    seen: list[float] = []
    app.controller.models.data.listeners.append(lambda job: job is not None and job.running and seen.append(job.progress))
    page.get_by_role("button", name="Auto-annotate").click()
    page.get_by_text("Auto-annotate finished").wait_for(timeout=60000)
    windows = store.windows()
    assert windows and all(w.source == "auto" for w in windows)
    assert any(0 < p < 1 for p in seen), f"no progress reported on the way: {seen}"
    page.get_by_text(f"{len(windows)} annotated window", exact=False).first.wait_for(timeout=10000)
    page.get_by_text("Skipped (the rest went on):").wait_for(timeout=10000)
    for task in {w.task for w in windows}:
        page.locator("td", has_text=task).first.wait_for(timeout=10000)
    page.get_by_text("No affordance labels yet").wait_for(timeout=10000)
    assert page.get_by_role("progressbar").evaluate_all(
        "bars => bars.some(b => b.getAttribute('aria-valuenow') === '100' && b.offsetParent !== null)")

    page.get_by_role("button", name="Extract labels").click()
    page.get_by_text("Extract labels finished").wait_for(timeout=60000)
    labels = np.load(FOLDERS.labels_path(app.config.recordings))
    tasks, counts = np.unique(labels["task"], return_counts=True)
    assert len(tasks) >= 1
    annotated = len({w.task for w in windows})
    page.get_by_text(f"of {annotated} annotated task").first.wait_for(timeout=10000)
    for task, count in zip(tasks, counts, strict=True):
        row = page.locator("tr", has_text=str(task))
        row.locator("td", has_text=str(count)).first.wait_for(timeout=10000)
    shot(page, "train-data", tmp_path)

    # a window saved by another process (another store object on the same file) shows within a few seconds
    other = AnnotationStore(FOLDERS.database_path(app.config.recordings))
    recording = next(iter(other.recordings()))
    other.add(recording, 2, 40, "open the drawer", task="open_drawer", source="human")
    page.get_by_text(f"· {len(windows) + 1} annotated windows ·").wait_for(timeout=5000)
    page.locator("tr", has_text="open_drawer").locator("strong", has_text="none").wait_for(timeout=5000)
    page.get_by_text("changed since the labels were extracted").wait_for(timeout=5000)


def test_the_runs_table_shows_figures_side_by_side_and_why_a_run_is_active(data_app, page, tmp_path):
    app = data_app
    models = app.controller.models
    table = page.locator("table", has_text="worse-affordance")
    table.wait_for(timeout=30000)
    for header in ("pixel error (px)", "depth error (cm)", "score"):
        table.locator("th", has_text=header).first.wait_for(timeout=10000)
    demo, worse = table.locator("tr", has_text="demo-affordance"), table.locator("tr", has_text="worse-affordance")
    best = json.loads((ROOT / "models" / "demo-affordance" / "metrics.json").read_text())
    shown = (figure(best["val_pixel_error"]), figure(100 * best["val_depth_error_m"]), figure(best["score"]))
    for row, figures in ((demo, shown), (worse, ("4.5", "2.1", "1.26"))):
        for value in figures:
            row.locator("td", has_text=value).first.wait_for(timeout=10000)
    demo.get_by_text("active (best kept evaluation)").wait_for(timeout=10000)
    table.locator("tr", has_text="broken-affordance").get_by_text("unusable:").wait_for(timeout=10000)

    models.set_active_run("worse-affordance")  # as `hulc2-app` or another app would: the table follows models/
    worse.get_by_text("active (chosen)").wait_for(timeout=10000)
    assert demo.get_by_text("active").count() == 0
    shot(page, "train-runs", tmp_path)
