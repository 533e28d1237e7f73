"""The app and the batch commands under damaged files, failing stops and a busy machine."""

import shutil
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import wait_for
from test_recovery import _flipped

from hulc2_app.annotate.auto import auto_annotate
from hulc2_app.annotate.labels import extract_all
from hulc2_app.annotate.store import AnnotationStore
from hulc2_app.record.reader import Recording, inspect
from hulc2_app.record.session import EnvRecording
from hulc2_app.tasks.play import scripted_play
from hulc2_app.ui.controller import AppController, UserError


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
    bad = _flipped(second, controller.recordings_dir, chunk=3, name="bad")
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
    bad = _flipped(second, tmp_path, chunk=5, name="z-bad")  # sorted after the good one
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

    recovered = Path(recover(_flipped(second, tmp_path, chunk=2, name="gap")).recovered)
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
