"""The app's server-side actions, without a browser: what every UI control calls."""


import numpy as np
import pytest
from conftest import wait_for

from hulc2_app.language import MAX_INSTRUCTION
from hulc2_app.record.reader import inspect
from hulc2_app.ui.controller import AppController, UserError


@pytest.fixture(scope="module")
def controller(tmp_path_factory):
    folder = tmp_path_factory.mktemp("app")
    (folder / "broken.mcap").write_text("not a recording")
    c = AppController(folder)
    c.start()
    yield c
    c.close()


def test_teleop_goal_moves_the_robot_and_records(controller):
    controller.reset(3)
    tcp0 = controller.tcp_pose()[0]
    goal, wxyz = controller.goal_pose()
    controller.set_target(goal + [0.06, -0.05, -0.08], wxyz)
    controller.set_gripper(False)
    sim_time = lambda: controller.loop.call(lambda env: (env.data.time, controller.loop.steps))  # noqa: E731
    time0, steps0 = sim_time()
    name = controller.start_recording()
    try:
        with pytest.raises(UserError, match="already running"):
            controller.start_recording()
        with pytest.raises(UserError, match="stop the recording"):
            controller.reset(1)
        wait_for(lambda: np.linalg.norm(controller.tcp_pose()[0] - tcp0 - [0.06, -0.05, -0.08]) < 0.01)
        wait_for(lambda: controller.status()["frames"] > 40, what="40 recorded frames")
        assert controller.status()["recording"]
    finally:
        path = controller.stop_recording()
    time1, steps1 = sim_time()
    # Counted, not timed: every step is 1/15 s of physics and every step while recording is a frame.
    assert time1 - time0 == pytest.approx((steps1 - steps0) / 15, abs=1e-6)
    assert 40 < inspect(path).frames <= steps1 - steps0
    assert path.name == f"{name}.mcap"
    with pytest.raises(UserError, match="no recording"):
        controller.stop_recording()
    with pytest.raises(UserError, match="valid"):
        controller.set_target([np.nan, 0, 0], wxyz)


def test_recordings_list_marks_damaged_files_and_annotation_errors_are_clear(controller):
    rows = controller.recordings()
    assert any(r.summary.damaged for r in rows) and any(not r.summary.damaged for r in rows)
    damaged = next(r for r in rows if r.summary.damaged)
    with pytest.raises(UserError, match="damaged"):
        controller.open_recording(damaged.summary.path)
    good = next(r for r in rows if not r.summary.damaged)
    recording = controller.open_recording(good.summary.path)
    n = len(recording)
    assert controller.frame(n - 1)["rgb_static"].shape == (200, 200, 3)
    with pytest.raises(UserError, match="outside"):
        controller.frame(n)
    for start, end, text, message in [(0, 10, "", "empty"), (0, 10, "x" * (MAX_INSTRUCTION + 1), "at most"),
                                      (5, n + 20, "lift it", "not inside"), (9, 3, "lift it", "start before end")]:
        with pytest.raises(UserError, match=message):
            controller.save_annotation(start, end, text)
    window = controller.save_annotation(0, n - 1, "move the gripper down and close it")
    assert [w.id for w in controller.annotations()] == [window.id]
    controller.update_annotation(window.id, 1, n - 2, "move down")
    assert controller.annotations()[0].text == "move down"
    task, text = controller.suggest(0, n - 1)
    assert (task, text) == (None, ""), "moving the free gripper completes no task"
    controller.delete_annotation(window.id)
    with pytest.raises(UserError, match="no annotation"):
        controller.delete_annotation(window.id)


def test_a_recording_deleted_while_open(controller, tmp_path):
    rows = [r for r in controller.recordings() if not r.summary.damaged]
    path = rows[0].summary.path
    controller.open_recording(path)
    moved = tmp_path / "moved.mcap"
    import shutil

    shutil.move(path, moved)
    try:
        with pytest.raises(UserError, match="deleted"):
            controller.frame(0)
        with pytest.raises(UserError, match="deleted"):
            controller.save_annotation(0, 5, "lift the block")
        with pytest.raises(UserError, match="gone"):
            controller.open_recording(path)
    finally:
        shutil.move(moved, path)


def test_the_oracle_suggests_the_task_a_window_shows(recorded):
    from hulc2_app.tasks.catalog import get_task

    folder, _, path, _, spans, _ = recorded
    c = AppController(folder, models=folder / "models")
    try:
        c.open_recording(path)
        for task, start, end in spans:
            assert c.suggest(start, end) == (task.name, get_task(task.name).train[0])
    finally:
        c.close()
