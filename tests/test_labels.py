import numpy as np

from hulc2_app.annotate.labels import extract_all, find_interactions
from hulc2_app.record.reader import Recording


def test_grasp_and_press_are_found(recorded, physics_env):
    _, _, path, block_start, spans, _ = recorded
    with Recording(path) as rec:
        frames = list(rec.iter_frames(images=False))
    found = list(find_interactions(frames, physics_env))
    kinds = [i.kind for i in found]
    assert "grasp" in kinds and "press" in kinds
    grasp = next(i for i in found if i.kind == "grasp")
    assert spans[0][1] <= grasp.frame <= spans[0][2]
    assert np.linalg.norm(grasp.point[:2] - block_start[:2]) < 0.02, "the grasp point is the block"
    press = next(i for i in found if i.kind == "press")
    assert spans[2][1] <= press.frame <= spans[2][2]
    assert np.linalg.norm(press.point[:2] - [0.40, 0.37]) < 0.02, "the press point is the red button"


def test_labels_point_at_the_object_in_both_cameras_inside_annotated_windows(recorded):
    folder, store, path, block_start, spans, env = recorded
    labels = extract_all(folder, store, horizon=30)
    stats = labels.stats()
    assert set(stats["per_task"]) == {"lift_red_block_table", "turn_on_red_light"}
    with Recording(path) as rec:
        from hulc2_app.annotate.labels import static_calibration

        static = static_calibration(rec)
    block_uv = static.project(block_start)[:2]
    for i in range(len(labels)):
        task, frame = labels.task[i], labels.frame[i]
        span = spans[0] if task == "lift_red_block_table" else spans[2]
        assert span[1] <= frame <= span[2] and frame < labels.interaction_frame[i] <= frame + 30
        assert labels.static_depth[i] > 0.5
        if task == "lift_red_block_table":
            assert np.linalg.norm(labels.static_uv[i] - block_uv) < 4.0
    # Right before the grasp the point is in the gripper camera's view, near the image centre.
    last = max(i for i in range(len(labels)) if labels.task[i] == "lift_red_block_table")
    assert np.all(np.isfinite(labels.gripper_uv[last]))
    assert np.linalg.norm(labels.gripper_uv[last] - [42, 42]) < 30
    saved = np.load(labels.save(folder / "labels.npz"))
    assert saved["static_uv"].shape == (len(labels), 2) and saved["text"][0] in (spans[0][0].train[0], spans[2][0].train[0])


def test_recordings_tab_marks_a_labelled_frame():
    from hulc2_app.ui.images import mark

    image = np.zeros((20, 20, 3), np.uint8)
    marked = mark(image, np.array([5.5, 9.2]))
    assert tuple(marked[9, 5]) == (255, 230, 0) and marked[9, 9].any() and not image.any()
    assert mark(image, np.array([np.nan, np.nan])) is image and mark(image, np.array([40.0, 3.0])) is image


def test_a_release_labels_placing_and_a_window_is_labelled_only_by_its_own_interaction(recorded, physics_env, tmp_path):
    from hulc2_app.annotate.labels import extract_recording, window_interaction
    from hulc2_app.annotate.store import AnnotationStore

    _, _, path, _, spans, _ = recorded
    (lift, l0, l1), (place, p0, p1), (press, b0, b1) = spans
    with Recording(path) as rec:
        frames = list(rec.iter_frames(images=False))
        found = list(find_interactions(frames, physics_env))
        assert [i.kind for i in found] == ["grasp", "release", "press"]
        grasp, release, button = found
        assert p0 <= release.frame <= p1 and release.since == grasp.frame
        assert [i.grip for i in found] == [1.0, -1.0, -1.0]  # open to grasp, closed to carry and to press
        assert grasp.approach[2] > 0.02 and button.approach[2] > 0.02  # play's hand came down from above
        assert window_interaction(found, l0, l1) is grasp and window_interaction(found, b0, b1) is button
        # a window that starts while the block is still carried is about the press, not the release before it
        assert window_interaction(found, release.frame - 10, b1) is button
        assert window_interaction(found, l0, p1) is grasp  # picked and released inside one window (a rotation)
        assert window_interaction(found, l0, p1, task=place.name) is release  # a pick and place: the place
        store = AnnotationStore(tmp_path / "place.sqlite3")
        store.register_recording(rec.recording_id, path, len(rec), rec.control_hz)
        store.add(rec.recording_id, p0, p1, place.train[0], task=place.name, source="auto")
        labels = extract_recording(rec, store, physics_env, horizon=10, frames=frames)
    assert len(labels) > 0 and set(labels.task) == {place.name} and set(labels.interaction_frame) == {release.frame}
    assert set(labels.grip) == {-1.0} and np.allclose(labels.world, release.point)
    # a release labels the whole carry inside its window, not only the horizon's last frames: a placing subtask
    # starts where the block was lifted, far from where it goes
    carry = list(range(max(p0, release.since), release.frame))
    assert len(carry) > 10 and sorted(labels.frame) == carry
