"""Text from outside the app is shown as text (issue 23): a recording's metadata, a run's folder, config and
metrics, the annotation store's texts and tasks, exception messages, a planner's lines and what a user typed reach
the browser's markdown escaped, never as markdown, HTML (viser renders raw HTML, scripts included) or an image
viser's server inlines from its own disk as a data URL."""

import dataclasses
import json
import re
import shutil
from pathlib import Path
from unittest import mock

import numpy as np
import pytest
from helpers import free_port
from helpers.recordings import crafted_recording
from PIL import Image
from viser._gui_handles import _parse_markdown

from hulc2_app.affordance.predict import Prediction
from hulc2_app.annotate.rows import Window
from hulc2_app.model_kinds import MODEL_KINDS
from hulc2_app.planning.api import Step
from hulc2_app.planning.plan import Plan
from hulc2_app.record.reader import Recording
from hulc2_app.training.run_folder import Run
from hulc2_app.ui.affordance_tab import result_text
from hulc2_app.ui.agent_tab import chain_table, models_text, plan_steps_table, plan_table, status_text
from hulc2_app.ui.annotation_editor import warning_text
from hulc2_app.ui.app import App, ServeConfig
from hulc2_app.ui.controller import AffordanceView
from hulc2_app.ui.data_jobs import DataJob
from hulc2_app.ui.data_panel import DataSummary, data_markdown
from hulc2_app.ui.errors import UserError
from hulc2_app.ui.plan_run import backend_text
from hulc2_app.ui.recordings import contradictions
from hulc2_app.ui.recordings_tab import summary_text
from hulc2_app.ui.train_tab import data_job_text, folders_text, runs_markdown, training_text
from hulc2_app.untrusted import markdown_text

DEMO_AFFORDANCE = Path(__file__).parents[1] / "models" / "demo-affordance"


@pytest.fixture(scope="module")
def png(tmp_path_factory) -> Path:
    """A real image on the server's disk: what viser would inline into the page for `![x](its path)`."""
    path = tmp_path_factory.mktemp("secret") / "secret.png"
    Image.fromarray(np.full((4, 4, 3), 200, np.uint8)).save(path)
    return path


@pytest.fixture(scope="module")
def hostile(png) -> str:
    """Markdown, an inlined image, HTML that runs script, a link, table pipes and a line break in one string."""
    return ("<img src=x onerror=alert(1)> <script>alert(2)</script> [a](javascript:alert(3)) **bold** | cell\n"
            f"next line `code` _under_ ![x]({png})")  # the image last: viser's pattern takes the path up to the last ")"


def assert_inert(markdown: str) -> None:
    """Nothing of a hostile text is markup: no image, link or tag, and viser inlines no file from it."""
    assert "data:image" not in _parse_markdown(markdown, None), markdown
    assert "![" not in markdown and "](" not in markdown, markdown
    lowered = markdown.lower()
    assert "<img" not in lowered and "<script" not in lowered, markdown


def assert_one_table(markdown: str) -> None:
    """Every row of the markdown's table has the header's cells: a hostile pipe or line break opened none."""
    rows = [line for line in markdown.splitlines() if line.startswith("|")]
    cells = {len(re.findall(r"(?<!\\)\|", row)) for row in rows}
    assert rows and len(cells) == 1, markdown


# ---------------------------------------------------------------- the builders
def test_a_recordings_summary_and_its_warnings_show_file_and_store_text_as_text(physics_env, tmp_path, hostile):
    path = crafted_recording(tmp_path, "hostile", physics_env, recording_id=hostile)
    with Recording(path) as recording:
        shown = summary_text(recording, {"windows": 1, "share_covered": 0.5})
    assert_inert(shown)
    assert "onerror=alert\\(1\\)&gt;" in shown, "the text is there to read, escaped"
    other = Window(7, hostile, 0, 20, hostile, hostile, "human", 0.0, 0.0)
    problems = contradictions((0, 20), "open the drawer", ["open_drawer"], None, [other])
    assert_inert(warning_text(problems))


def test_the_data_panel_shows_file_names_and_tasks_as_text(hostile):
    data = DataSummary("recordings", 1, 300, 20.0, (f"{hostile}.mcap: {hostile}",), {hostile: 2, "open_drawer": 1},
                       {hostile: 3}, 0)
    for summary in (data, dataclasses.replace(data, labelled_per_task=None)):
        shown = data_markdown(summary)
        assert_inert(shown)
        assert_one_table(shown)


def test_the_runs_table_shows_run_folders_and_their_files_as_text(hostile):
    kind = MODEL_KINDS["affordance"]
    figures = {"val_pixel_error": hostile, "val_depth_error_m": 0.01, "score": float("nan"), "epoch": hostile}
    runs = [Run(hostile, Path(hostile), 2.0, figures, [figures], problem=hostile),
            Run("good", Path("good"), 1.0, {"val_pixel_error": 3.0, "val_depth_error_m": 0.02, "score": 0.5, "epoch": 2})]
    shown = runs_markdown(kind, runs, runs[1], hostile)
    assert_inert(shown)
    assert_one_table(shown)
    assert "| good | 3 | 2 | 0.5 | epoch 2 / 0 |" in shown, "the good run's figures as before"


def test_the_train_tabs_lines_show_jobs_and_folders_as_text(hostile):
    failed = DataJob("Extract labels", state="failed", error=UserError(hostile), result={"skipped": [hostile]})
    running = DataJob("Auto-annotate", progress=0.5, text=hostile)
    done = DataJob("Extract labels", state="done", result={"labelled_frames": 3, "windows": 1, "saved": f"/x/{hostile}"})
    for job in (failed, running, done):
        assert_inert(data_job_text(job))
    job = mock.Mock(kind=MODEL_KINDS["policy"], state="failed", progress=0.5, evals=[], error=hostile)
    job.name = hostile
    assert_inert(training_text(job))
    # a running job says what it does between steps (the child's phase line: its words as text)
    running = mock.Mock(kind=MODEL_KINDS["affordance"], state="running", progress=0.0, evals=[], error=None,
                        phase="rendering the arm-away frames (40%)")
    running.name = "run"
    assert training_text(running).endswith("· " + markdown_text("rendering the arm-away frames (40%)"))
    running.phase = hostile
    assert_inert(training_text(running))
    assert_inert(folders_text(Path(hostile), 3, Path(hostile)))


def test_the_agent_tabs_tables_show_instructions_plans_and_errors_as_text(hostile):
    assert_inert(models_text({"kind": "hulc2", "models": {"affordance": hostile, "policy": None}}))
    status = {"loading": hostile, "load_error": hostile, "instruction": hostile, "phase": "policy",
              "judged": {"task": "lift_red_block_table"}, "steps": 1, "budget": 180, "approach_steps": 0,
              "run_kind": "hulc2", "verdict": {"success": False, "text": hostile}, "chain": [], "running": False,
              "seed": None, "completed": 0, "prediction": None,
              "recording": {"frames": None, "saved": f"/recordings/{hostile}", "failure": hostile}}
    assert_inert(status_text(status))
    row = {"instruction": hostile, "result": hostile, "steps": 3, "approach_steps": 0, "call": hostile, "retry": 1}
    for table in (chain_table([row]), plan_table({"instruction": hostile, "edited": False, "backend": "openai",
                                                 "replans": [{"after": 0, "why": hostile}], "rows": [row],
                                                 "done": False, "stopped": hostile})):
        assert_inert(table)
        assert_one_table(table)
    plan = Plan(hostile, "openai", "", [], [Step(hostile, hostile, hostile)], skipped=[hostile])
    assert_inert(plan_steps_table(plan))
    assert_one_table(plan_steps_table(plan))
    assert_inert(plan_steps_table(Plan(hostile, "openai", "", [], [], skipped=[hostile])))


def test_the_affordance_result_shows_the_instruction_and_run_as_text(hostile):
    prediction = Prediction(np.full((200, 200), 1 / 200**2), np.array([10.0, 20.0]), 1.2, 0.01, np.zeros(3))
    run = Run(hostile, Path(hostile), 1.0, None)
    assert_inert(result_text(AffordanceView(prediction, np.zeros((200, 200, 3), np.uint8), run, hostile, 3, None)))


def test_the_planner_backend_shows_its_settings_as_text(monkeypatch, png, hostile):
    monkeypatch.setenv("HULC2_LLM_BASE_URL", f"http://127.0.0.1:9/<img src=x onerror=alert(1)>![x]({png})")
    monkeypatch.setenv("HULC2_LLM_MODEL", hostile)
    assert_inert(backend_text("openai"))


# ---------------------------------------------------------------- the app
@pytest.fixture(scope="module")
def app(physics_env, tmp_path_factory, hostile):
    """The app on a recording whose id is hostile (annotated with hostile text and task), beside a run folder named
    and configured with hostile text."""
    folder = tmp_path_factory.mktemp("shown")
    recordings, models = folder / "recordings", folder / "models"
    recordings.mkdir()
    crafted_recording(recordings, "hostile", physics_env, frames=40, recording_id=hostile)
    run = models / "<img src=x onerror=alert(1)>"
    shutil.copytree(DEMO_AFFORDANCE, run)
    (run / "config.json").write_text(json.dumps({**json.loads((run / "config.json").read_text()),
                                                 "format_version": hostile}))
    app = App(ServeConfig(port=free_port(), recordings=str(recordings), models=str(models), view_meshes="low"))
    yield app
    app.close()


def test_a_crafted_recording_opened_in_the_recordings_tab_is_shown_as_text(app, hostile):
    tab = app.recordings
    tab.refresh(None)
    assert tab.controller.recording_open and tab.controller.opened.recording_id == hostile, "opened at start"
    for handle in (tab.summary, tab.editor.warning):
        assert_inert(handle._markdown)
    assert "onerror=alert\\(1\\)&gt;" in tab.summary._markdown
    one_line = hostile.replace("\n", " ")  # the store refuses a line break in a text
    app.controller.store.add(hostile, 0, 30, one_line, task=one_line)
    tab.editor.text.value = "open the drawer"
    tab.editor._save(None)  # overlaps the hostile window with another text: a warning first
    assert tab.editor.warning.visible and "onerror=alert\\(1\\)&gt;" in tab.editor.warning.content
    assert_inert(tab.editor.warning._markdown)
    app.train.refresh_data()
    for handle in (app.train.data, app.train.data_panel, app.train.table):
        assert_inert(handle._markdown)
    assert "unusable" in app.train.table._markdown


def test_an_error_quoting_a_run_folder_is_shown_as_text(app, hostile):
    tab = app.affordance
    tab.text.value = hostile  # a text edit predicts quietly: the error goes in the result line
    assert "Cannot predict" in tab.result._markdown
    assert_inert(tab.result._markdown)


def test_predict_says_it_is_predicting_and_the_button_waits(app, monkeypatch):
    tab, seen = app.affordance, {}

    def predicting(texts, frame):
        seen.update(line=tab.result.content, disabled=tab.predict_button.disabled)
        raise UserError("no model here")

    monkeypatch.setattr(app.controller, "predict_affordances", predicting)
    tab._predict(None, quiet=True)
    assert seen["line"].startswith("Predicting ...") and seen["disabled"] is True
    assert not tab.predict_button.disabled and "Cannot predict" in tab.result.content
