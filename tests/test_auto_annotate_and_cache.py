import numpy as np
import pytest

from hulc2_app.annotate.auto import WINDOW_RANGE, auto_annotate
from hulc2_app.annotate.store import AnnotationStore
from hulc2_app.record.cache import CacheConfig, build_cache
from hulc2_app.record.reader import Recording
from hulc2_app.record.session import EnvRecording
from hulc2_app.tasks.catalog import get_task
from hulc2_app.tasks.oracle import detect, task_done
from hulc2_app.tasks.play import scripted_play
from hulc2_app.tasks.symbolic import snapshot


@pytest.fixture(scope="module")
def folder(render_env, tmp_path_factory):
    out = tmp_path_factory.mktemp("play")
    for seed in (1, 2):
        session = EnvRecording(render_env, out, source="scripted", seed=seed)
        scripted_play(render_env, 600, seed, on_step=session.step, on_reset=session.start)
        session.close()
    return out


def test_auto_annotation_labels_windows_the_oracle_confirms(folder, physics_env):
    store = AnnotationStore(folder / "annotations.sqlite3")
    report = auto_annotate(folder, store, fraction=0.01, seed=0)
    assert report.recordings == 2 and report.frames == 1200
    windows = store.windows()
    assert len(windows) == report.added == 12  # 1% of the frames
    recordings = store.recordings()
    lo, hi = WINDOW_RANGE
    for w in windows:
        assert lo <= w.length <= hi and w.source == "auto"
        task = get_task(w.task)
        assert w.text in task.train
        with Recording(recordings[w.recording_id]["path"]) as rec:
            start, end = rec.frame(w.start_frame, images=False), rec.frame(w.end_frame, images=False)
            before = rec.frame(w.end_frame - 1, images=False)
        physics_env.set_state(start["state"])
        first = snapshot(physics_env)
        physics_env.set_state(end["state"])
        assert task_done(task, first, snapshot(physics_env))
        physics_env.set_state(before["state"])
        assert not detect(first, snapshot(physics_env)), "a window ends the frame its task is first seen done"
    assert len({(w.task, w.recording_id, w.end_frame) for w in windows}) == len(windows), "one window per task done"
    again = auto_annotate(folder, store, fraction=0.01, seed=1)
    assert again.added == 0 and len(store.windows()) == 12, "running again tops up to the share, it does not add it twice"
    more = auto_annotate(folder, store, fraction=0.015, seed=1)
    assert len(store.windows()) == 12 + more.added and more.added > 0


def test_cache_holds_the_decoded_frames_per_settings(folder, tmp_path):
    path = sorted(folder.glob("*.mcap"))[0]
    cached = build_cache(path, tmp_path, CacheConfig(static_size=200, gripper_size=84))
    with Recording(path) as rec:
        frame = rec.frame(123)
    np.testing.assert_array_equal(cached["rgb_static"][123], frame["rgb_static"])
    np.testing.assert_array_equal(cached["rgb_gripper"][123], frame["rgb_gripper"])
    np.testing.assert_allclose(cached["robot_obs"][123], frame["robot_obs"], rtol=1e-6)
    np.testing.assert_allclose(cached["rel"][123], frame["rel"], rtol=1e-6)
    assert build_cache(path, tmp_path, CacheConfig(static_size=200, gripper_size=84)).folder == cached.folder
    small = build_cache(path, tmp_path, CacheConfig(static_size=96, gripper_size=64))
    assert small.folder != cached.folder and small["rgb_static"].shape == (600, 96, 96, 3)
    assert (cached.folder / "meta.json").is_file(), "the cache of other settings stays (another consumer's)"
    batch = small.sample_windows(np.random.default_rng(0), batch=8, length=32)
    assert batch["rgb_static"].shape == (8, 32, 96, 96, 3) and batch["rel"].shape == (8, 32, 7)
    with pytest.raises(IndexError):
        small.windows(np.array([590]), 32)
