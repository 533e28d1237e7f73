import multiprocessing as mp
import shutil
import sqlite3

import numpy as np
import pytest

from hulc2_app.annotate.store import SCHEMA_VERSION, AnnotationError, AnnotationStore, StoreError
from hulc2_app.language import MAX_INSTRUCTION


@pytest.fixture
def store(tmp_path):
    s = AnnotationStore(tmp_path / "annotations.sqlite3")
    s.register_recording("rec-a", tmp_path / "a.mcap", 1000, 15.0)
    s.register_recording("rec-b", tmp_path / "b.mcap", 500, 15.0)
    return s


def test_create_edit_delete(store):
    w = store.add("rec-a", 10, 60, "  open   the drawer ", task="open_drawer")
    assert (w.text, w.start_frame, w.end_frame, w.source, w.length) == ("open the drawer", 10, 60, "human", 51)
    w2 = store.update(w.id, end_frame=70, text="pull the drawer open")
    assert (w2.end_frame, w2.text, w2.task) == (70, "pull the drawer open", "open_drawer") and w2.updated >= w.updated
    store.delete(w.id)
    assert store.windows() == []
    with pytest.raises(AnnotationError, match="no annotation"):
        store.delete(w.id)


@pytest.mark.parametrize("recording, start, end, text, message", [
    ("rec-a", 60, 10, "x", "start before end"),
    ("rec-a", 10, 10, "x", "start before end"),
    ("rec-a", -1, 10, "x", "inside"),
    ("rec-b", 400, 500, "x", "frames 0..499"),
    ("rec-a", 0, 10, "   ", "empty"),
    ("rec-a", 0, 10, "a" * (MAX_INSTRUCTION + 1), "at most 500"),
    ("rec-zzz", 0, 10, "x", "unknown recording"),
])
def test_invalid_windows_are_rejected_with_clear_messages(store, recording, start, end, text, message):
    with pytest.raises(AnnotationError, match=message):
        store.add(recording, start, end, text)
    assert store.windows() == []


def test_an_invalid_edit_changes_nothing(store):
    w = store.add("rec-a", 10, 60, "lift the red block")
    with pytest.raises(AnnotationError):
        store.update(w.id, end_frame=5000)
    assert store.get(w.id) == w


def _writer(path: str, worker: int, count: int) -> None:
    s = AnnotationStore(path)
    for i in range(count):
        s.add("rec-a", i, i + 32, f"worker {worker} window {i}", source="auto")


def test_two_processes_writing_at_once_lose_no_rows(store):
    context = mp.get_context("spawn")
    workers = [context.Process(target=_writer, args=(str(store.path), k, 150)) for k in range(2)]
    for p in workers:
        p.start()
    for p in workers:
        p.join(120)
        assert p.exitcode == 0
    rows = store.windows()
    assert len(rows) == 300 and len({w.id for w in rows}) == 300


def test_coverage_and_exports(store, tmp_path):
    store.add("rec-a", 0, 63, "open the drawer", task="open_drawer", source="auto")
    store.add("rec-a", 32, 95, "close the drawer", task="close_drawer")
    store.add("rec-b", 100, 131, "turn on the red light", task="turn_on_red_light")
    cov = store.coverage()
    assert cov["frames"] == 1500 and cov["windows"] == 3 and cov["windows_per_frame"] == pytest.approx(3 / 1500)
    assert cov["frames_covered"] == 96 + 32 and cov["per_task"]["open_drawer"] == 1
    assert cov["per_task_per_hour"]["open_drawer"] == pytest.approx(1 / (1500 / 15 / 3600))
    assert store.coverage(tasks=["open_drawer", "stack_block"])["per_task"]["stack_block"] == 0
    assert cov["per_source"] == {"human": 2, "auto": 1}
    assert store.coverage("rec-b")["windows"] == 1
    data = np.load(store.export_calvin(tmp_path / "auto_lang_ann.npy"), allow_pickle=True).item()
    assert data["language"]["ann"][0] == "open the drawer" and data["info"]["indx"][0] == (0, 63)
    assert data["info"]["recording"] == ["rec-a", "rec-a", "rec-b"]
    assert "close the drawer" in store.export_json(tmp_path / "windows.json").read_text()


def _folder_with_store(root):
    folder = root / "recordings"
    folder.mkdir()
    (folder / "a.mcap").write_bytes(b"a recording")
    store = AnnotationStore(folder / "annotations.sqlite3")
    store.register_recording("rec-a", folder / "a.mcap", 1000, 15.0)
    store.add("rec-a", 0, 63, "open the drawer", task="open_drawer")
    return folder


def test_a_moved_or_copied_recordings_folder_keeps_its_annotations(tmp_path):
    folder = _folder_with_store(tmp_path)
    moved = shutil.move(folder, tmp_path / "elsewhere")
    copied = shutil.copytree(moved, tmp_path / "copy")
    for place in (moved, copied):
        store = AnnotationStore(place / "annotations.sqlite3")
        assert store.recordings()["rec-a"]["path"] == str(place / "a.mcap")
        assert [w.text for w in store.windows("rec-a")] == ["open the drawer"]


def test_a_store_of_absolute_paths_is_migrated_and_a_newer_one_refused(tmp_path):
    folder = _folder_with_store(tmp_path)
    with sqlite3.connect(folder / "annotations.sqlite3") as conn:  # as version 0 wrote it: the path as given
        conn.execute("UPDATE recordings SET path=?", (str(folder / "a.mcap"),))
        conn.execute("PRAGMA user_version=0")
    moved = shutil.move(folder, tmp_path / "moved")
    store = AnnotationStore(moved / "annotations.sqlite3")
    assert store.recordings()["rec-a"]["path"] == str(moved / "a.mcap")
    with sqlite3.connect(moved / "annotations.sqlite3") as conn:
        assert conn.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION
        assert conn.execute("SELECT path FROM recordings").fetchone()[0] == "a.mcap"
        conn.execute(f"PRAGMA user_version={SCHEMA_VERSION + 1}")
    with pytest.raises(StoreError, match="newer hulc2-app"):
        AnnotationStore(moved / "annotations.sqlite3")


def test_the_revision_changes_with_every_write_from_any_connection(tmp_path):
    """Views poll revision() to refresh: a write through another store object (another process) changes it."""
    store = AnnotationStore(tmp_path / "a.sqlite3")
    store.register_recording("r", tmp_path / "r.mcap", 200, 15.0)
    before = store.revision()
    assert store.revision() == before
    other = AnnotationStore(tmp_path / "a.sqlite3")
    window = other.add("r", 0, 40, "open the drawer")
    after_add = store.revision()
    assert after_add != before
    other.update(window.id, text="pull the drawer open")
    assert store.revision() != after_add
