"""The annotation store: language windows over recordings in SQLite (WAL), never in the MCAP files.

Every call opens its own connection, so several processes (the UI, `annotate auto`, a notebook)
can write at once; WAL and a busy timeout serialise them without losing rows. A damaged database file
is refused with StoreError and never written to: what to salvage from it is the user's decision.
Recording paths are stored relative to the database's folder, so a recordings folder moved or copied
with its database keeps its annotations (stores of schema version 0 held the paths as given: opening
one converts them). The schema version is SQLite's user_version; a newer one is refused.

What every writer saves goes through add/update, which refuse text that hides or reorders itself. What is read is
checked row by row: a row another tool wrote (bytes as text, a NULL, a word for a frame, a path out of the folder)
is left out of recordings() and windows(), named with why by unreadable(), and never changed.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import sqlite3
import time
from collections.abc import Iterable, Iterator
from pathlib import Path

import numpy as np

from hulc2_app.annotate.rows import (
    SOURCES,
    Window,
    found_path,
    is_whole,
    outside_problem,
    recording_name,
    shown_value,
    window_problem,
)
from hulc2_app.errors import Hulc2Error
from hulc2_app.files import file_key
from hulc2_app.language import clean_instruction
from hulc2_app.untrusted import terminal_text, text_problem

SCHEMA_VERSION = 1  # 1: recording paths relative to the database's folder
# SQLite's primary error codes that say the file cannot be reached or written now, not that its content is bad.
_NOT_THE_CONTENT = {sqlite3.SQLITE_BUSY, sqlite3.SQLITE_LOCKED, sqlite3.SQLITE_PERM, sqlite3.SQLITE_READONLY,
                    sqlite3.SQLITE_CANTOPEN, sqlite3.SQLITE_IOERR, sqlite3.SQLITE_FULL}
_SCHEMA = """
CREATE TABLE IF NOT EXISTS recordings (
    id TEXT PRIMARY KEY,
    path TEXT NOT NULL,
    frames INTEGER NOT NULL CHECK (frames >= 0),
    control_hz REAL NOT NULL,
    registered REAL NOT NULL
);
CREATE TABLE IF NOT EXISTS windows (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    recording_id TEXT NOT NULL REFERENCES recordings(id) ON DELETE CASCADE,
    start_frame INTEGER NOT NULL,
    end_frame INTEGER NOT NULL,
    text TEXT NOT NULL,
    task TEXT,
    source TEXT NOT NULL CHECK (source IN ('human', 'auto')),
    created REAL NOT NULL,
    updated REAL NOT NULL,
    CHECK (start_frame >= 0 AND start_frame < end_frame)
);
CREATE INDEX IF NOT EXISTS windows_by_recording ON windows (recording_id, start_frame);
"""
_WINDOW_COLUMNS = "id, recording_id, start_frame, end_frame, text, task, source, created, updated"
_RECORDING_COLUMNS = "rowid, id, path, frames, control_hz"


class AnnotationError(Hulc2Error, ValueError):
    """An annotation that cannot be stored as given; the message says what to change."""


class StoreError(AnnotationError):
    """The annotation database file cannot be used (damaged, not SQLite, unreadable); the message names
    the file and what to do. An AnnotationError, so whatever reports refused annotations reports it too."""


class AnnotationStore:
    """recordings/annotations.sqlite3 (or any path)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with self._connect() as conn:
            # A file damaged past its first page opens fine and fails later, in the middle of some
            # command: check every page now (a few ms for an annotation database), before writing.
            if conn.execute("PRAGMA quick_check(1)").fetchone()[0] != "ok":  # its text lists pages
                raise StoreError(self._unreadable("database disk image is malformed"))
            conn.executescript(_SCHEMA)
            self._migrate(conn)

    def _migrate(self, conn: sqlite3.Connection) -> None:
        """Bring a store of an older schema to this one; refuse a newer one (it may hold what this app cannot
        keep)."""
        version = conn.execute("PRAGMA user_version").fetchone()[0]
        if version > SCHEMA_VERSION:
            raise StoreError(f"{self.path} was written by a newer hulc2-app (annotation schema {version}, this one "
                             f"reads up to {SCHEMA_VERSION}); update hulc2-app to use it")
        if version == SCHEMA_VERSION:
            return
        conn.execute("BEGIN IMMEDIATE")  # one process migrates; the others then see the new version
        try:
            if conn.execute("PRAGMA user_version").fetchone()[0] < SCHEMA_VERSION:
                for recording_id, stored in conn.execute("SELECT id, path FROM recordings").fetchall():
                    conn.execute("UPDATE recordings SET path=? WHERE id=?",
                                 (self._relative(found_path(stored, self.path.parent)), recording_id))
                conn.execute(f"PRAGMA user_version={SCHEMA_VERSION}")
            conn.execute("COMMIT")
        except BaseException:
            conn.execute("ROLLBACK")
            raise

    def revision(self) -> tuple:
        """Changes whenever any process writes the store (its files' sizes and times): views poll it to refresh
        what they show after an annotation is saved here, in another tab or by `annotate` on the command line."""
        return file_key(self.path), file_key(self.path.with_name(self.path.name + "-wal"))

    def _relative(self, path: str | Path) -> str:
        """How a recording's path is stored: relative to the database's folder."""
        return os.path.relpath(Path(path).absolute(), self.path.parent.absolute())

    def _resolve(self, stored: str) -> str:
        """A stored path as a usable one (relative paths are from the database's folder)."""
        return str(self.path.parent / stored)

    @contextlib.contextmanager
    def _connect(self) -> Iterator[sqlite3.Connection]:
        """A connection; StoreError (never a write) if the file is not a readable annotation database."""
        # SQLite takes a 0-byte file for a new database and would write a schema into it; ours are
        # empty only between creation and the journal-mode pragma below (microseconds), so an empty one
        # is a crash right after creation or a bad copy.
        if self.path.is_file() and self.path.stat().st_size == 0:
            raise StoreError(f"{self.path} is not a readable annotation database (it is empty, 0 bytes: nothing to "
                             "salvage). Delete it or move it aside to start a new one.")
        try:
            conn = sqlite3.connect(self.path, timeout=30.0, isolation_level=None)
            try:
                conn.execute("PRAGMA journal_mode=WAL")
                conn.execute("PRAGMA foreign_keys=ON")
                conn.execute("PRAGMA busy_timeout=30000")
                yield conn
            finally:
                conn.close()
        except (sqlite3.IntegrityError, sqlite3.ProgrammingError):
            raise  # a query of this module's is wrong, not the file
        except sqlite3.DatabaseError as exc:
            if getattr(exc, "sqlite_errorcode", 0) & 0xFF in _NOT_THE_CONTENT:
                raise StoreError(f"{self.path} cannot be used right now ({exc}); check that no other program "
                                 "holds it locked, that it and its folder are writable and the disk has room") from None
            raise StoreError(self._unreadable(str(exc))) from None

    def _unreadable(self, reason: str) -> str:
        return (f"{self.path} is not a readable annotation database ({reason}). Move it aside to start a new one; "
                f"`sqlite3 {self.path} .recover` can salvage its rows.")

    # ---------------------------------------------------------------- recordings
    def register_recording(self, recording_id: str, path: str | Path, frames: int, control_hz: float) -> None:
        """Make a recording known (again); windows can only refer to known recordings."""
        with self._connect() as conn:
            conn.execute(
                "INSERT INTO recordings (id, path, frames, control_hz, registered) VALUES (?, ?, ?, ?, ?) "
                "ON CONFLICT(id) DO UPDATE SET path=excluded.path, frames=excluded.frames, control_hz=excluded.control_hz",
                (recording_id, self._relative(path), int(frames), float(control_hz), time.time()),
            )

    def recordings(self) -> dict[str, dict]:
        """Every known recording, by id: its path (inside the database's folder), frames and control rate; rows that
        are not a recording's are left out (unreadable() names them)."""
        with self._connect() as conn:
            rows = conn.execute(f"SELECT {_RECORDING_COLUMNS} FROM recordings ORDER BY id").fetchall()
        return {r[1]: {"path": self._resolve(r[2]), "frames": r[3], "control_hz": r[4]} for r in rows
                if self._recording_problem(r) is None}

    def _recording_problem(self, row: tuple) -> str | None:
        """What in a recordings row (as _RECORDING_COLUMNS lists them) cannot be a recording's, None if it is one."""
        _, recording_id, path, frames, control_hz = row
        if not isinstance(recording_id, str):
            return f"its id is {shown_value(recording_id)}, not text"
        if not isinstance(path, str):
            return f"its path is {shown_value(path)}, not a path"
        if not is_whole(frames) or frames < 0:
            return f"its frame count is {shown_value(frames)}, not a number of frames"
        if not isinstance(control_hz, int | float) or not 0 < control_hz < math.inf:
            return f"its control rate is {shown_value(control_hz)}, not a rate in Hz"
        # the stored path is the database folder's: it may only name a file in that folder
        problem = outside_problem(self.path.parent / path, self.path.parent)
        return None if problem is None else f'its path "{terminal_text(path)}" is {problem}'

    def unreadable(self) -> list[str]:
        """Each row that recordings() and windows() leave out (another tool wrote it: bytes as text, a NULL, a word
        for a frame, a path out of the folder), named with why and how to fix it; the rows are left as they are."""
        fix = f"fix or delete the row with `sqlite3 {self.path}`"
        with self._connect() as conn:
            recordings = conn.execute(f"SELECT {_RECORDING_COLUMNS} FROM recordings ORDER BY rowid").fetchall()
            windows = conn.execute(f"SELECT {_WINDOW_COLUMNS} FROM windows ORDER BY id").fetchall()
        out = []
        for row in recordings:
            problem = self._recording_problem(row)
            if problem is not None:
                name = f"recording {terminal_text(row[1])}" if isinstance(row[1], str) else f"recording row {row[0]}"
                out.append(f"{name} in {self.path}: {problem}; {fix}")
        for row in windows:
            problem = window_problem(row)
            if problem is not None:
                out.append(f"annotation {row[0]} (recording {recording_name(row[1])}) in {self.path}: {problem}; {fix}")
        return out

    # ---------------------------------------------------------------- windows
    def _validate(self, conn: sqlite3.Connection, recording_id: str, start: int, end: int, text: str,
                  task: str | None, source: str) -> str:
        """The window's text as stored; AnnotationError says what to change."""
        row = conn.execute("SELECT frames FROM recordings WHERE id = ?", (recording_id,)).fetchone()
        if row is None:
            raise AnnotationError(f"unknown recording {recording_id!r}: open or register it before annotating")
        frames = row[0]
        if not is_whole(frames):
            raise AnnotationError(f"recording {recording_id!r} in {self.path} has a frame count of {shown_value(frames)}; "
                                  "open it again to register it anew")
        if not (isinstance(start, int | np.integer) and isinstance(end, int | np.integer)):
            raise AnnotationError("start and end must be whole frame numbers")
        if not 0 <= start < end <= frames - 1:
            raise AnnotationError(
                f"window {start}..{end} is not inside the recording (frames 0..{frames - 1}) with start before end"
            )
        try:
            text = clean_instruction(text)
        except ValueError as exc:
            raise AnnotationError(f"{exc}: describe what happens in the window") from None
        problem = text_problem(text)
        if problem is not None:  # NUL, a bidi override: text that would read as other text than it is
            raise AnnotationError(f"the instruction cannot be saved: {problem}")
        if task is not None:
            if not isinstance(task, str):
                raise AnnotationError(f"a task name is text, not {type(task).__name__}")
            problem = text_problem(task)
            if problem is not None:
                raise AnnotationError(f'the task name "{terminal_text(task)}" cannot be saved: {problem}')
        if source not in SOURCES:
            raise AnnotationError(f"source must be one of {SOURCES}")
        return text

    def add(self, recording_id: str, start_frame: int, end_frame: int, text: str, task: str | None = None,
            source: str = "human") -> Window:
        """Store a new window; AnnotationError says what is wrong with invalid input."""
        now = time.time()
        with self._connect() as conn:
            conn.execute("BEGIN IMMEDIATE")
            try:
                text = self._validate(conn, recording_id, start_frame, end_frame, text, task, source)
                cursor = conn.execute(
                    "INSERT INTO windows (recording_id, start_frame, end_frame, text, task, source, created, updated)"
                    " VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                    (recording_id, int(start_frame), int(end_frame), text, task, source, now, now),
                )
                conn.execute("COMMIT")
            except BaseException:
                conn.execute("ROLLBACK")
                raise
            return self.get(cursor.lastrowid, conn)

    def get(self, window_id: int, conn: sqlite3.Connection | None = None) -> Window:
        if conn is None:
            with self._connect() as own:
                return self.get(window_id, own)
        row = conn.execute(f"SELECT {_WINDOW_COLUMNS} FROM windows WHERE id = ?", (window_id,)).fetchone()
        if row is None:
            raise AnnotationError(f"there is no annotation with id {window_id} (deleted?)")
        problem = window_problem(row)
        if problem is not None:
            raise AnnotationError(f"annotation {window_id} in {self.path} cannot be read: {problem}; delete it and "
                                  "annotate the window again")
        return Window(*row)

    def update(self, window_id: int, *, start_frame: int | None = None, end_frame: int | None = None,
               text: str | None = None, task: str | None = None) -> Window:
        """Edit a window's range, text or task."""
        with self._connect() as conn:
            conn.execute("BEGIN IMMEDIATE")
            try:
                old = self.get(window_id, conn)
                start = old.start_frame if start_frame is None else start_frame
                end = old.end_frame if end_frame is None else end_frame
                new_task = old.task if task is None else task
                new_text = self._validate(conn, old.recording_id, start, end, old.text if text is None else text,
                                          new_task, old.source)
                conn.execute(
                    "UPDATE windows SET start_frame=?, end_frame=?, text=?, task=?, updated=? WHERE id=?",
                    (int(start), int(end), new_text, new_task, time.time(), window_id),
                )
                conn.execute("COMMIT")
            except BaseException:
                conn.execute("ROLLBACK")
                raise
            return self.get(window_id, conn)

    def delete(self, window_id: int) -> None:
        with self._connect() as conn:
            if conn.execute("DELETE FROM windows WHERE id = ?", (window_id,)).rowcount == 0:
                raise AnnotationError(f"there is no annotation with id {window_id} (already deleted?)")

    def windows(self, recording_id: str | None = None, source: str | None = None) -> list[Window]:
        """The windows (of one recording, of one source), in order; rows that are not a window's are left out
        (unreadable() names them)."""
        query, args = f"SELECT {_WINDOW_COLUMNS} FROM windows", []
        conditions = []
        if recording_id is not None:
            conditions.append("recording_id = ?")
            args.append(recording_id)
        if source is not None:
            conditions.append("source = ?")
            args.append(source)
        if conditions:
            query += " WHERE " + " AND ".join(conditions)
        with self._connect() as conn:
            rows = conn.execute(query + " ORDER BY recording_id, start_frame, id", args).fetchall()
        return [Window(*r) for r in rows if window_problem(r) is None]

    # ---------------------------------------------------------------- statistics and export
    def coverage(self, recording_id: str | None = None, tasks: Iterable[str] = ()) -> dict:
        """Windows versus frames (CALVIN's "1%" is windows ~ 1% of frames), share of frames covered, and windows
        per task, in all and per hour of recording (tasks: names listed even without windows)."""
        recordings = self.recordings()
        if recording_id is not None:
            if recording_id not in recordings:
                raise AnnotationError(f"unknown recording {recording_id!r}")
            recordings = {recording_id: recordings[recording_id]}
        frames = sum(r["frames"] for r in recordings.values())
        windows = [w for w in self.windows() if w.recording_id in recordings]
        covered = 0
        for rid, rec in recordings.items():
            mask = np.zeros(rec["frames"], dtype=bool)
            for w in windows:
                if w.recording_id == rid:
                    mask[w.start_frame:w.end_frame + 1] = True
            covered += int(mask.sum())
        per_task: dict[str, int] = dict.fromkeys(tasks, 0)
        for w in windows:
            per_task[w.task or "(none)"] = per_task.get(w.task or "(none)", 0) + 1
        hours = sum(r["frames"] / r["control_hz"] for r in recordings.values() if r["control_hz"] > 0) / 3600
        return {
            "recordings": len(recordings),
            "frames": frames,
            "windows": len(windows),
            "windows_per_frame": len(windows) / frames if frames else 0.0,
            "frames_covered": covered,
            "share_covered": covered / frames if frames else 0.0,
            "hours": hours,
            "per_task": dict(sorted(per_task.items())),
            "per_task_per_hour": {t: n / hours for t, n in sorted(per_task.items())} if hours else {},
            "per_source": {s: sum(w.source == s for w in windows) for s in SOURCES},
        }

    def export_json(self, path: str | Path) -> Path:
        path = Path(path)
        data = {"recordings": self.recordings(), "windows": [w.__dict__ for w in self.windows()]}
        path.write_text(json.dumps(data, indent=2))
        return path

    def export_calvin(self, path: str | Path) -> Path:
        """CALVIN's auto_lang_ann layout as .npy: language ann/task and info indx (start, end inclusive).

        Embeddings are added by the language module when a model is trained; recording ids go along
        in info['recording'] since our frames are indexed per recording.
        """
        windows = self.windows()
        data = {
            "language": {"ann": [w.text for w in windows], "task": [w.task or "" for w in windows]},
            "info": {"indx": [(w.start_frame, w.end_frame) for w in windows],
                     "recording": [w.recording_id for w in windows]},
        }
        path = Path(path)
        np.save(path, np.array(data, dtype=object), allow_pickle=True)
        return path
