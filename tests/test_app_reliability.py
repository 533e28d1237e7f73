"""The app and the batch commands under damaged files, failing stops and a busy machine."""

import json
import os
import shutil
import time
from pathlib import Path

import numpy as np
import pytest
from helpers import free_port, wait_for
from helpers.recordings import crafted_recording, flipped

from hulc2_app.annotate.auto import auto_annotate
from hulc2_app.annotate.labels import extract_all
from hulc2_app.annotate.store import AnnotationStore
from hulc2_app.config import FOLDERS
from hulc2_app.model_kinds import MODEL_KINDS
from hulc2_app.record import schemas
from hulc2_app.record.reader import Recording
from hulc2_app.record.session import EnvRecording
from hulc2_app.record.summary import inspect
from hulc2_app.tasks.play import scripted_play
from hulc2_app.ui.app import App, ServeConfig
from hulc2_app.ui.controller import AppController, UserError
from hulc2_app.ui.data_panel import DataFacts
from hulc2_app.ui.models import ModelsController
from hulc2_app.ui.train_tab import runs_markdown

DEMOS = Path(__file__).parents[1] / "models"
# metrics.json as a crash, an editor or another program could leave it (each with both kinds' figures where it has any)
DAMAGED_METRICS = {
    "text": '{"val_pixel_error": "abc", "val_depth_error_m": 0.01, "val_nll": "abc", "val_gripper_accuracy": 0.9}',
    "other-keys": '{"x": 1}',
    "not-json": "{not json",
    "a-list": "[1, 2]",
    "nan": '{"val_pixel_error": NaN, "val_depth_error_m": 0.01, "val_nll": NaN, "val_gripper_accuracy": 0.9}',
}


@pytest.fixture(scope="module")
def second(render_env, tmp_path_factory) -> Path:
    """Another recording (its own id) to damage beside a good one."""
    session = EnvRecording(render_env, tmp_path_factory.mktemp("second"), source="scripted", seed=5, name="second")
    scripted_play(render_env, 150, 5, on_step=session.step, on_reset=session.start)
    return session.close()


@pytest.fixture
def controller(tmp_path):
    c = AppController(tmp_path / "recordings", models=tmp_path / "models")
    c.start()
    yield c
    c.close()


def test_a_flipped_bit_is_found_on_open_and_marked(controller, second):
    bad = flipped(second, controller.recordings_dir, chunk=3, name="bad")
    row = next(r for r in controller.recordings.recordings() if r.summary.path == str(bad))
    assert not row.summary.damaged  # the summary at the end of the file is intact
    with pytest.raises(UserError, match=r"damaged .*after frame 44.*hulc2-app recover"):
        controller.recordings.open_recording(bad)
    row = next(r for r in controller.recordings.recordings() if r.summary.path == str(bad))
    assert row.summary.damaged and "[damaged]" in row.label


def test_a_failing_stop_says_so_and_leaves_no_recording_running(controller):
    name = controller.teleop.start_recording()
    wait_for(lambda: controller.teleop.recording_status()["frames"] >= 20)
    part = controller.recordings_dir / f"{name}.mcap.part"
    part.unlink()  # the file vanished under the recorder (a user, a cleaner)
    with pytest.raises(UserError, match="could not be finalised"):
        controller.teleop.stop_recording()
    assert not controller.teleop.recording
    controller.teleop.start_recording()  # and the next one works
    wait_for(lambda: controller.teleop.recording_status()["frames"] >= 5)
    assert inspect(controller.teleop.stop_recording()).frames >= 5


def test_a_slow_simulation_warns_and_the_recording_says_its_real_rate(controller):
    controller.teleop.loop.add_listener(lambda env, obs, info: time.sleep(0.085))  # a busy machine: ~10 Hz
    name = controller.teleop.start_recording()
    wait_for(lambda: controller.teleop.status()["slow"] is not None)
    assert "below its 15 Hz" in controller.teleop.status()["slow"]
    wait_for(lambda: controller.teleop.recording_status()["frames"] >= 30)
    path = controller.teleop.stop_recording()
    assert controller.teleop.status()["slow"] is None  # only while recording
    summary = inspect(path)
    assert summary.real_rate_hz is not None and summary.real_rate_hz < 13, summary.real_rate_hz
    assert name in path.name


def test_a_damaged_file_is_skipped_by_the_batch_commands(recorded, second, tmp_path):
    folder, _, path, *_ = recorded
    shutil.copy(path, tmp_path / path.name)
    bad = flipped(second, tmp_path, chunk=5, name="z-bad")  # sorted after the good one
    store = AnnotationStore(tmp_path / "annotations.sqlite3")
    with Recording(path) as good:
        store.register_recording(good.recording_id, tmp_path / path.name, len(good), good.control_hz)
        for w in AnnotationStore(folder / "annotations.sqlite3").windows(good.recording_id):
            store.add(good.recording_id, w.start_frame, w.end_frame, w.text, task=w.task, source="auto")
    store.register_recording("second", bad, 150, 15.0)
    store.add("second", 0, 140, "lift the red block")
    labels = extract_all(tmp_path, store)
    assert len(labels) > 0 and set(labels.recording_id) == {inspect(path).recording_id}
    assert len(labels.skipped) == 1 and "z-bad.mcap" in labels.skipped[0] and "damaged" in labels.skipped[0]
    report = auto_annotate(tmp_path, store, fraction=0.05, seed=0)
    assert report.added > 0 and any("z-bad.mcap" in s for s in report.skipped)


def test_auto_annotation_never_spans_a_dropped_stretch(second, tmp_path):
    from hulc2_app.record.recovery import recover

    recovered = Path(recover(flipped(second, tmp_path, chunk=2, name="gap")).recovered)
    store = AnnotationStore(tmp_path / "annotations.sqlite3")
    auto_annotate(tmp_path, store, fraction=0.05, seed=0, window_range=(2, 140), oversample=40)
    windows = store.windows()
    assert windows and all(not (w.start_frame <= 29 < w.end_frame) for w in windows)
    assert inspect(recovered).jumps == [29]
    np.testing.assert_equal(len(windows), len({(w.start_frame, w.end_frame) for w in windows}))


def test_the_app_starts_beside_bad_unfinished_files(tmp_path, second):
    folder = tmp_path / "recordings"
    folder.mkdir()
    (folder / "empty.mcap.part").write_bytes(b"")
    (folder / "text.mcap.part").write_text("no")
    (folder / "folder.mcap.part").mkdir()
    data = second.read_bytes()
    (folder / "cut.mcap.part").write_bytes(data[: len(data) // 2])
    c = AppController(folder, models=tmp_path / "models")
    try:
        lines = sorted(r.describe() for r in c.recovered)
        assert len(lines) == 4 and sum(line.startswith("left ") for line in lines) == 3
        assert any(line.startswith("recovered cut.mcap.part") for line in lines)
        assert (folder / "empty.mcap.part").read_bytes() == b"" and (folder / "text.mcap.part").read_text() == "no"
        assert any(r.summary.path.endswith("cut.mcap") for r in c.recordings.recordings())
    finally:
        c.close()


# ---------------------------------------------------------------- files the app cannot use
class Browser:
    """What a client handle gets from a tab: its notifications."""

    def __init__(self) -> None:
        self.notifications: list[tuple[str, str]] = []

    def add_notification(self, title: str, body: str, **_) -> None:
        self.notifications.append((title, body))


def _run_copy(demo: str, folder: Path) -> Path:
    """A run folder with the demo's files, its weights linked (never written: only metrics and config are edited)."""
    shutil.copytree(DEMOS / demo, folder, ignore=shutil.ignore_patterns("model.pt"))
    os.symlink(DEMOS / demo / "model.pt", folder / "model.pt")
    return folder


def _models_with_damaged_files(folder: Path) -> Path:
    """A models folder with the demo affordance run and policy ("good", "good-policy"), copies of each with a
    damaged metrics.json, and a policy whose config.json asks for a model no machine could build."""
    models = folder / "models"
    _run_copy("demo-affordance", models / "good")
    _run_copy("demo-policy", models / "good-policy")
    for name, text in DAMAGED_METRICS.items():
        (_run_copy("demo-affordance", models / name) / "metrics.json").write_text(text)
        (_run_copy("demo-policy", models / f"{name}-policy") / "metrics.json").write_text(text)
    huge = _run_copy("demo-policy", models / "huge-policy")
    config = json.loads((huge / "config.json").read_text())
    (huge / "config.json").write_text(json.dumps({**config, "model": {**config["model"], "d_model": 2**31}}))
    return models


def test_damaged_run_files_make_their_run_unusable_and_the_rest_goes_on(tmp_path):
    models = _models_with_damaged_files(tmp_path)
    controller = ModelsController(models, tmp_path / "recordings", AnnotationStore(tmp_path / "annotations.sqlite3"))
    try:
        for kind, good in (("affordance", "good"), ("policy", "good-policy")):
            runs = controller.runs(kind)
            damaged = [r for r in runs if r.name != good]
            assert len(damaged) == len(DAMAGED_METRICS) + (kind == "policy") and not any(r.usable for r in damaged)
            for run in damaged:
                assert str(run.path / ("config.json" if run.name == "huge-policy" else "metrics.json")) in run.problem
                assert "(unusable)" in run.label
            assert controller.active_run(kind).name == good and controller.active_reason(kind) == "the only usable run"
            table = runs_markdown(MODEL_KINDS[kind], runs, controller.active_run(kind), controller.active_reason(kind))
            assert table.count("unusable: ") == len(damaged)
        huge = next(r for r in controller.runs("policy") if r.name == "huge-policy")
        assert "describes a policy this version cannot build" in huge.problem
    finally:
        controller.close()


def test_the_app_starts_beside_recordings_and_runs_it_cannot_use(physics_env, tmp_path):
    """Files edited or made elsewhere: each one that cannot be opened is named with why when chosen and marked in the
    list, the others open (an event that is not JSON is left out), and no byte of any file changes."""
    folder = tmp_path / "recordings"
    folder.mkdir()
    bad = {"z-start": {"start_ns": "abc"}, "y-cameras": {"cameras": "{not json"},
           "x-no-state": {"drop": (schemas.SIM_STATE,)}}  # the newest first in the list: opened at start
    for name, changes in bad.items():
        crafted_recording(folder, name, physics_env, **changes)
    crafted_recording(folder, "b-events", physics_env, frames=20, events=(b"{not json", b"[1, 2]"))
    good = crafted_recording(folder, "a-good", physics_env, frames=20)
    before = {p: p.read_bytes() for p in folder.glob("*.mcap")}
    app = App(ServeConfig(port=free_port(), recordings=str(folder), models=str(_models_with_damaged_files(tmp_path)),
                          view_meshes="low"))
    try:
        tab, browser = app.recordings, Browser()
        assert not tab.controller.recording_open, "the newest could not be opened at start; nothing else was"
        for name in (*bad, "b-events", "a-good"):
            label = next(label for label, row in tab.rows.items() if Path(row.summary.path).stem == name)
            with tab._quietly():
                tab.choice.value = label
            tab._open(browser)
            if name in bad:
                title, body = browser.notifications.pop()
                assert title == "Cannot do that" and f"{name}.mcap" in body, body
            else:
                assert not browser.notifications and tab.controller.opened.path.stem == name
        assert tab.controller.opened.path == good
        rows = {Path(row.summary.path).stem: row for row in tab.controller.recordings()}
        assert all(rows[name].summary.damaged and "[damaged]" in rows[name].label for name in bad)
        assert not rows["a-good"].summary.damaged and not rows["b-events"].summary.damaged
        assert {p: p.read_bytes() for p in before} == before
        assert app.train.table._markdown.count("unusable: ") == len(DAMAGED_METRICS)
    finally:
        app.close()


def _saved(save, path: Path, *args, **arrays) -> bytes:
    """The bytes numpy writes for the arrays (save: np.save or np.savez)."""
    save(path, *args, **arrays)
    return path.read_bytes()


def test_a_labels_file_that_is_not_ours_is_as_if_there_were_none(physics_env, tmp_path):
    """The Train tab's data panel reads the labels file at start-up: an empty, cut or foreign one must not stop it."""
    crafted_recording(tmp_path, "one", physics_env)
    store = AnnotationStore(tmp_path / "annotations.sqlite3")
    with Recording(tmp_path / "one.mcap") as recording:
        store.register_recording(recording.recording_id, recording.path, len(recording), recording.control_hz)
        store.add(recording.recording_id, 0, 2, "open the drawer", task="open_drawer")
    labels, scratch = FOLDERS.labels_path(tmp_path), tmp_path / "scratch.npz"
    good = _saved(np.savez, scratch, recording_id=np.array(["one"]), task=np.array(["open_drawer"]))
    bad = {"empty": b"", "cut short": good[:200], "an .npy": _saved(np.save, tmp_path / "scratch.npy", np.zeros(3)),
           "rows that do not pair": _saved(np.savez, scratch, recording_id=np.array(["one", "two"]), task=np.array(["x"])),
           "no rows": _saved(np.savez, scratch, recording_id=np.array("one"), task=np.array("x"))}
    facts = DataFacts(tmp_path, store)
    labels.write_bytes(good)
    assert facts.summary().labelled_per_task == {"open_drawer": 1}
    for name, data in bad.items():
        labels.write_bytes(data)
        os.utime(labels, ns=(time.time_ns(), time.time_ns()))  # a new version even within the clock's resolution
        assert facts.summary().labelled_per_task is None, name
