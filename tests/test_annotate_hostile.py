"""Hostile input to the annotation store and the folder commands (issue 23): text that hides or reorders itself,
rows written into the database by hand, recordings with bad metadata or one id in two files, and paths that lead
out of the recordings folder. Each bad thing is named with why and skipped; the rest is done."""

import json
import os
import shutil
import sqlite3
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

from hulc2_app.annotate import labels
from hulc2_app.annotate.auto import auto_annotate, scan
from hulc2_app.annotate.labels import extract_all
from hulc2_app.annotate.store import AnnotationError, AnnotationStore
from hulc2_app.cli import main
from hulc2_app.record.reader import Recording
from hulc2_app.record.schemas import EVENTS, METADATA_NAME, ROBOT_OBS
from hulc2_app.record.session import EnvRecording
from hulc2_app.record.summary import inspect

TINY_FRAMES = 20
ESCAPE = "../" * 30 + "etc/passwd"  # more `..` than any folder is deep: /etc/passwd
BAD_METADATA = {"b-start.mcap": {"recording_id": "bad-start", "start_ns": "abc"},
                "c-cameras.mcap": {"recording_id": "bad-cameras", "cameras": "{not json"}}
BAD_EVENTS = "d-events.mcap"  # its /events messages are not JSON: nothing these commands read
NO_CAMERA = "e-no-camera.mcap"  # valid JSON without the static camera labels extract projects with


def _rewritten(source: Path, target: Path, metadata: dict[str, str] | None = None, frames: int | None = None,
               bad_events: bool = False) -> Path:
    """A copy of a recording with its app metadata changed, cut to its first frames, or with /events messages that
    are not JSON (one is added if it has none)."""
    with open(source, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        messages = list(reader.iter_messages())
        extra = [(m.name, dict(m.metadata)) for m in reader.iter_metadata()]
    frame_times = sorted(m.log_time for _, c, m in messages if c.topic == ROBOT_OBS)
    cut = frame_times[frames] if frames is not None and frames < len(frame_times) else None
    with open(target, "wb") as out:
        writer = Writer(out)
        writer.start()
        schemas = {sid: writer.register_schema(s.name, s.encoding, s.data) for sid, s in summary.schemas.items()}
        channels = {cid: writer.register_channel(c.topic, c.message_encoding, schemas.get(c.schema_id, 0), c.metadata)
                    for cid, c in summary.channels.items()}
        events = next(channels[cid] for cid, c in summary.channels.items() if c.topic == EVENTS)
        if bad_events and not any(c.topic == EVENTS for _, c, _ in messages):
            writer.add_message(events, frame_times[0], b"{not json", frame_times[0])
        for _, channel, message in messages:
            if cut is not None and message.log_time >= cut:
                continue
            data = b"{not json" if bad_events and channel.topic == EVENTS else message.data
            writer.add_message(channels[channel.id], message.log_time, data, message.publish_time, message.sequence)
        for name, data in extra:
            writer.add_metadata(name, {**data, **(metadata or {})} if name == METADATA_NAME else data)
        writer.finish()
    return target


def _hostile_folder(source: Path, folder: Path) -> Path:
    """A recordings folder: a good copy of source (a.mcap) and copies of it whose metadata or events are bad."""
    folder.mkdir()
    shutil.copy2(source, folder / "a.mcap")
    for name, metadata in BAD_METADATA.items():
        _rewritten(source, folder / name, metadata)
    _rewritten(source, folder / BAD_EVENTS, {"recording_id": "bad-events"}, bad_events=True)
    _rewritten(source, folder / NO_CAMERA, {"recording_id": "no-camera", "cameras": "{}"})
    return folder


def _names(skipped: list, *names: str) -> None:
    """Each file name is in one of the skipped lines."""
    for name in names:
        assert any(name in str(line) for line in skipped), (name, skipped)


@pytest.fixture(scope="module")
def tiny(render_env, tmp_path_factory) -> Path:
    """A recording of TINY_FRAMES frames of random motion (for the commands that decode every image)."""
    rng = np.random.default_rng(0)
    session = EnvRecording(render_env, tmp_path_factory.mktemp("tiny"), source="scripted", seed=0)
    session.start(render_env.reset(seed=0))
    for _ in range(TINY_FRAMES):
        action = np.append(rng.uniform(-1, 1, 6), 1.0)
        session.step(action, *render_env.step(action))
    return session.close()


# ---------------------------------------------------------------- 1: text that hides or reorders itself
@pytest.mark.parametrize("text", ["lift the\x00 red block", "lift the \u202ekcolb der", "lift the\u200b red block"])
def test_text_that_hides_or_reorders_itself_is_refused(tmp_path, text):
    store = AnnotationStore(tmp_path / "annotations.sqlite3")
    store.register_recording("rec", tmp_path / "rec.mcap", 100, 15.0)
    with pytest.raises(AnnotationError, match="reorder"):
        store.add("rec", 0, 40, text)
    window = store.add("rec", 0, 40, "lift the red block")
    with pytest.raises(AnnotationError, match="reorder"):
        store.update(window.id, text=text)
    with pytest.raises(AnnotationError, match="task"):
        store.add("rec", 0, 40, "lift the red block", task=text)
    with pytest.raises(AnnotationError, match="task"):
        store.add("rec", 0, 40, "lift the red block", task=b"lift")
    assert [(w.text, w.task) for w in store.windows()] == [("lift the red block", None)]


# ---------------------------------------------------------------- 2: rows written into the database by hand
def _hand_written_store(folder: Path) -> tuple[Path, dict[str, int]]:
    """folder/annotations.sqlite3 whose windows table another tool made without NOT NULL or CHECK, holding good
    windows and rows changed by hand; (its path, window id by what was done to it)."""
    path = folder / "annotations.sqlite3"
    conn = sqlite3.connect(path)
    conn.execute("CREATE TABLE windows (id INTEGER PRIMARY KEY AUTOINCREMENT, recording_id TEXT, start_frame INTEGER,"
                 " end_frame INTEGER, text TEXT, task TEXT, source TEXT, created REAL, updated REAL)")
    conn.close()
    store = AnnotationStore(path)
    store.register_recording("rec-a", folder / "a.mcap", 1000, 15.0)
    store.register_recording("rec-b", folder / "b.mcap", 1000, 15.0)
    damage = {"blob text": "text = X'00ff'", "blob task": "task = X'01'", "null text": "text = NULL",
              "unknown source": "source = 'robot'", "word frame": "start_frame = 'ten'"}
    ids = {what: store.add("rec-a", 10 * k, 10 * k + 40, f"open the drawer, take {k}", task="open_drawer").id
           for k, what in enumerate(["good", *damage])}
    ids["good b"] = store.add("rec-b", 0, 40, "close the drawer").id
    conn = sqlite3.connect(path)
    with conn:
        for what, change in damage.items():
            conn.execute(f"UPDATE windows SET {change} WHERE id = ?", (ids[what],))
        conn.execute("UPDATE recordings SET frames = 'many' WHERE id = 'rec-b'")
    conn.close()
    return path, ids


def test_rows_written_by_hand_are_named_and_skipped_and_left_as_they_are(tmp_path, capsys):
    path, ids = _hand_written_store(tmp_path)
    store = AnnotationStore(path)
    assert [w.id for w in store.windows()] == [ids["good"], ids["good b"]]
    assert list(store.recordings()) == ["rec-a"]
    problems = store.unreadable()
    for what, words in {"blob text": "BLOB", "blob task": "task", "null text": "NULL", "unknown source": "robot",
                        "word frame": "ten"}.items():
        line = next((p for p in problems if f"annotation {ids[what]} " in p), None)
        assert line is not None and words in line and "rec-a" in line, (what, problems)
    assert any("rec-b" in p and "many" in p for p in problems), problems
    with pytest.raises(AnnotationError, match="BLOB"):
        store.get(ids["blob text"])
    assert store.coverage()["windows"] == 1  # rec-b's row is unreadable: its window counts for no recording
    exported = json.loads(store.export_json(tmp_path / "windows.json").read_text())
    assert [w["id"] for w in exported["windows"]] == [ids["good"], ids["good b"]]
    calvin = np.load(store.export_calvin(tmp_path / "auto_lang_ann.npy"), allow_pickle=True).item()
    assert calvin["language"]["ann"] == ["open the drawer, take 0", "close the drawer"]
    for command in (["export", "--format", "json", "--out", str(tmp_path / "cli.json")],
                    ["export", "--format", "calvin", "--out", str(tmp_path / "cli.npy")], ["stats"]):
        assert main(["annotate", *command, "--recordings", str(tmp_path), "--json"]) == 0, capsys.readouterr().err
        result = json.loads(capsys.readouterr().out)
        assert len(result["skipped"]) == len(problems), result
    conn = sqlite3.connect(path)
    assert conn.execute("SELECT text FROM windows WHERE id = ?", (ids["blob text"],)).fetchone()[0] == b"\x00\xff"
    assert conn.execute("SELECT task FROM windows WHERE id = ?", (ids["blob task"],)).fetchone()[0] == b"\x01"
    conn.close()


# ---------------------------------------------------------------- 3: recordings with bad metadata
def test_auto_annotation_and_labels_skip_files_with_bad_metadata_by_name(recorded, tmp_path):
    _, _, source, *_ = recorded
    folder = _hostile_folder(source, tmp_path / "recordings")
    store = AnnotationStore(folder / "annotations.sqlite3")
    good = inspect(source).recording_id
    report = auto_annotate(folder, store, fraction=0.01, seed=0)
    _names(report.skipped, *BAD_METADATA)
    assert len(report.skipped) == len(BAD_METADATA), report.skipped
    assert report.added > 0 and {w.recording_id for w in store.windows()} == {good, "bad-events", "no-camera"}
    for recording_id in ("bad-start", "bad-cameras"):
        store.add(recording_id, 0, 40, "lift the red block")
    found = extract_all(folder, store, horizon=30)
    _names(found.skipped, *BAD_METADATA, NO_CAMERA)
    assert len(found) > 0 and set(found.recording_id) == {good, "bad-events"}


def test_cache_build_skips_files_with_bad_metadata_by_name(tiny, tmp_path, capsys):
    folder = _hostile_folder(tiny, tmp_path / "recordings")
    assert main(["cache", "build", "--recordings", str(folder), "--quiet", "--json"]) == 0, capsys.readouterr().err
    result = json.loads(capsys.readouterr().out)
    assert sorted(b["recording"] for b in result["built"]) == ["a.mcap", BAD_EVENTS, NO_CAMERA]
    assert sorted(s["recording"] for s in result["skipped"]) == sorted(BAD_METADATA)


# ---------------------------------------------------------------- 4: one recording id in two files
def test_copies_of_a_recording_are_annotated_once_and_named(recorded, tmp_path):
    _, _, source, *_ = recorded
    folder = tmp_path / "recordings"
    folder.mkdir()
    shutil.copy2(source, folder / "a.mcap")
    shutil.copy2(source, folder / "b-copy.mcap")
    _rewritten(source, folder / "c-recovered.mcap", frames=30)  # a shorter file of the same id, registered last
    store = AnnotationStore(folder / "annotations.sqlite3")
    report = auto_annotate(folder, store, fraction=0.01, seed=0)
    assert report.recordings == 1 and report.added > 0
    _names(report.skipped, "b-copy.mcap", "c-recovered.mcap")
    assert all("a.mcap" in line for line in report.skipped), report.skipped
    (row,) = store.recordings().values()
    assert Path(row["path"]).name == "a.mcap" and row["frames"] == inspect(source).frames


# ---------------------------------------------------------------- 5: paths that lead out of the folder
def test_store_paths_out_of_the_folder_are_never_opened(tmp_path, monkeypatch):
    folder = tmp_path / "recordings"
    folder.mkdir()
    os.symlink("loop.mcap", folder / "loop.mcap")  # a link to itself
    store = AnnotationStore(folder / "annotations.sqlite3")
    for recording_id, path in (("escape", folder / "x.mcap"), ("absolute", folder / "y.mcap"),
                               ("looped", folder / "loop.mcap")):
        store.register_recording(recording_id, path, 100, 15.0)
        store.add(recording_id, 0, 40, "lift the red block")
    conn = sqlite3.connect(store.path)
    with conn:
        conn.execute("UPDATE recordings SET path = ? WHERE id = 'escape'", (ESCAPE,))
        conn.execute("UPDATE recordings SET path = '/etc/passwd' WHERE id = 'absolute'")
    conn.close()
    opened = []

    class Spy(Recording):
        def __init__(self, path):
            opened.append(Path(path))
            super().__init__(path)

    monkeypatch.setattr(labels, "Recording", Spy)
    assert store.recordings() == {}
    found = extract_all(folder, store)
    assert opened == [] and len(found) == 0
    for recording_id, words in (("escape", "outside"), ("absolute", "outside"), ("looped", "symlink loop")):
        assert any(recording_id in line and words in line for line in found.skipped), (recording_id, found.skipped)


def test_symlink_loops_are_named_and_links_the_user_made_are_read(tiny, tmp_path, capsys):
    folder = tmp_path / "recordings"
    folder.mkdir()
    os.symlink("loop.mcap", folder / "loop.mcap")
    os.symlink(tiny, folder / "linked.mcap")  # a recording kept elsewhere, linked in by the user
    valid, skipped = scan(folder, AnnotationStore(folder / "annotations.sqlite3"))
    assert len(skipped) == 1 and "loop.mcap" in skipped[0] and "symlink loop" in skipped[0], skipped
    assert [Path(v.path).name for v in valid] == ["linked.mcap"]
    assert main(["cache", "build", "--recordings", str(folder), "--quiet", "--json"]) == 0, capsys.readouterr().err
    result = json.loads(capsys.readouterr().out)
    assert [b["recording"] for b in result["built"]] == ["linked.mcap"]
    problems = {s["recording"]: s["problem"] for s in result["skipped"]}
    assert list(problems) == ["loop.mcap"] and "symlink loop" in problems["loop.mcap"], problems
