"""The app's server-side actions, without a browser: what every UI control calls."""


import numpy as np
import pytest
from helpers import wait_for

from hulc2_app.errors import Hulc2Error
from hulc2_app.language import MAX_INSTRUCTION
from hulc2_app.record.summary import inspect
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
    controller.teleop.reset(3)
    tcp0 = controller.teleop.tcp_pose()[0]
    goal, wxyz = controller.teleop.goal_pose()
    controller.teleop.set_target(goal + [0.06, -0.05, -0.08], wxyz)
    controller.teleop.set_gripper(False)
    sim_time = lambda: controller.teleop.loop.call(lambda env: (env.data.time, controller.teleop.loop.steps))  # noqa: E731
    time0, steps0 = sim_time()
    name = controller.teleop.start_recording()
    try:
        with pytest.raises(UserError, match="already running"):
            controller.teleop.start_recording()
        with pytest.raises(UserError, match="stop the recording"):
            controller.teleop.reset(1)
        wait_for(lambda: np.linalg.norm(controller.teleop.tcp_pose()[0] - tcp0 - [0.06, -0.05, -0.08]) < 0.01)
        wait_for(lambda: controller.teleop.status()["frames"] > 40, what="40 recorded frames")
        assert controller.teleop.status()["recording"]
    finally:
        path = controller.teleop.stop_recording()
    time1, steps1 = sim_time()
    # Counted, not timed: every step is 1/15 s of physics and every step while recording is a frame.
    assert time1 - time0 == pytest.approx((steps1 - steps0) / 15, abs=1e-6)
    assert 40 < inspect(path).frames <= steps1 - steps0
    assert path.name == f"{name}.mcap"
    with pytest.raises(UserError, match="no recording"):
        controller.teleop.stop_recording()
    with pytest.raises(UserError, match="valid"):
        controller.teleop.set_target([np.nan, 0, 0], wxyz)


def test_recordings_list_marks_damaged_files_and_annotation_errors_are_clear(controller):
    rows = controller.recordings.recordings()
    assert any(r.summary.damaged for r in rows) and any(not r.summary.damaged for r in rows)
    damaged = next(r for r in rows if r.summary.damaged)
    with pytest.raises(UserError, match="damaged"):
        controller.recordings.open_recording(damaged.summary.path)
    good = next(r for r in rows if not r.summary.damaged)
    recording = controller.recordings.open_recording(good.summary.path)
    n = len(recording)
    assert controller.recordings.frame(n - 1)["rgb_static"].shape == (200, 200, 3)
    with pytest.raises(UserError, match="outside"):
        controller.recordings.frame(n)
    for start, end, text, message in [(0, 10, "", "empty"), (0, 10, "x" * (MAX_INSTRUCTION + 1), "at most"),
                                      (5, n + 20, "lift it", "not inside"), (9, 3, "lift it", "start before end")]:
        with pytest.raises(Hulc2Error, match=message):
            controller.recordings.save_annotation(start, end, text)
    window = controller.recordings.save_annotation(0, n - 1, "move the gripper down and close it")
    assert [w.id for w in controller.recordings.annotations()] == [window.id]
    controller.recordings.update_annotation(window.id, 1, n - 2, "move down")
    assert controller.recordings.annotations()[0].text == "move down"
    task, text = controller.recordings.suggest(0, n - 1)
    assert (task, text) == (None, ""), "moving the free gripper completes no task"
    controller.recordings.delete_annotation(window.id)
    with pytest.raises(Hulc2Error, match="no annotation"):
        controller.recordings.delete_annotation(window.id)


def test_a_recording_deleted_while_open(controller, tmp_path):
    rows = [r for r in controller.recordings.recordings() if not r.summary.damaged]
    path = rows[0].summary.path
    controller.recordings.open_recording(path)
    moved = tmp_path / "moved.mcap"
    import shutil

    shutil.move(path, moved)
    try:
        with pytest.raises(UserError, match="deleted"):
            controller.recordings.frame(0)
        with pytest.raises(UserError, match="deleted"):
            controller.recordings.save_annotation(0, 5, "lift the block")
        with pytest.raises(UserError, match="gone"):
            controller.recordings.open_recording(path)
    finally:
        shutil.move(moved, path)


def test_the_oracle_suggests_the_task_a_window_shows(recorded):
    from hulc2_app.tasks.catalog import get_task

    folder, _, path, _, spans, _ = recorded
    c = AppController(folder, models=folder / "models")
    try:
        c.recordings.open_recording(path)
        for task, start, end in spans:
            assert c.recordings.suggest(start, end) == (task.name, get_task(task.name).train[0])
    finally:
        c.close()


def test_concurrent_callbacks_on_the_open_recording_agree(recorded):
    """viser runs callbacks in a thread pool: suggestions, frames and labels at once share one file and env."""
    from concurrent.futures import ThreadPoolExecutor

    folder, _, path, _, spans, _ = recorded
    c = AppController(folder, models=folder / "models")
    try:
        c.recordings.open_recording(path)
        expected_labels = c.recordings.frame_labels()
        expected = [c.recordings.suggest(start, end) for _, start, end in spans]
        frames = [c.recordings.frame(k, images=False)["state"] for k in range(0, 60, 7)]

        def work(i: int):
            c.recordings._open_labels = None  # as a save does: labels are recomputed
            return ([c.recordings.suggest(start, end) for _, start, end in spans],
                    [c.recordings.frame(k, images=False)["state"] for k in range(0, 60, 7)],
                    sorted(c.recordings.frame_labels()))

        with ThreadPoolExecutor(4) as pool:
            for suggestions, states, labelled in pool.map(work, range(8)):
                assert suggestions == expected and labelled == sorted(expected_labels)
                for a, b in zip(states, frames, strict=True):
                    np.testing.assert_array_equal(a, b)
    finally:
        c.close()
