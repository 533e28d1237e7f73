"""What a row of the annotation store must hold to be read: the window a row describes, the checks a row another
tool wrote must pass (its values as a message shows them), and where a stored recording path may lead."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from hulc2_app.files import symlink_loop
from hulc2_app.untrusted import terminal_text

SOURCES = ("human", "auto")  # who wrote a window: a person, or `annotate auto`


def shown_value(value: object) -> str:
    """A stored value that does not belong in its column, as a message shows it: its kind, and its text or number
    escaped (never raw bytes or control characters)."""
    if value is None:
        return "empty (NULL)"
    if isinstance(value, bytes):
        return f"{len(value)} bytes (a BLOB)"
    if isinstance(value, str):
        return f'the text "{terminal_text(value)}"'
    return f"the number {value}"


def recording_name(value: object) -> str:
    """A recording id read from a row, as a message names it."""
    return terminal_text(value) if isinstance(value, str) else shown_value(value)


def is_whole(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def outside_problem(path: Path, folder: Path) -> str | None:
    """Why path is not one of folder's files (None if it is), as what it is instead: a path out of the folder (`..`,
    an absolute path elsewhere), a symlink loop, a name no file can have. A path read from a file (a store row) can
    name any file on the machine; only a path that lies inside the folder is opened. The check is on the path as
    written, not where links lead: a link the user put into the folder (recordings kept on another disk) is theirs."""
    if "\x00" in str(path):
        return "a name with a NUL character, which no file can have"
    if symlink_loop(path):
        return "a symlink loop (the link leads back to itself), not a file; remove the link"
    written, home = Path(os.path.abspath(path)), Path(os.path.abspath(folder))
    if not written.is_relative_to(home):
        return (f"a path outside {terminal_text(home)} (it names {terminal_text(written)}): only files inside the "
                "folder are opened")
    return None


def found_path(stored: str, folder: Path) -> Path:
    """Where a version-0 store's recording is now: its path as stored (relative to the working folder then),
    else a file of that name beside the database (the folder was moved), else the stored path unchanged."""
    path = Path(stored)
    if not path.exists() and (folder / path.name).exists():
        return folder / path.name
    return path


@dataclass(frozen=True)
class Window:
    """A language-annotated window: frames start_frame..end_frame inclusive."""

    id: int
    recording_id: str
    start_frame: int
    end_frame: int
    text: str
    task: str | None
    source: str
    created: float
    updated: float

    @property
    def length(self) -> int:
        return self.end_frame - self.start_frame + 1


def window_problem(row: tuple) -> str | None:
    """What in a windows row (as _WINDOW_COLUMNS lists them) cannot be a window's, None if it is a window."""
    _, recording_id, start, end, text, task, source, created, updated = row
    if not isinstance(recording_id, str):
        return f"its recording is {shown_value(recording_id)}, not a recording id"
    for name, frame in (("start", start), ("end", end)):
        if not is_whole(frame):
            return f"its {name} frame is {shown_value(frame)}, not a frame number"
    if not 0 <= start < end:
        return f"its frames {start}..{end} are not a window (from frame 0 on, start before end)"
    if not isinstance(text, str):
        return f"its text is {shown_value(text)}, not text"
    if task is not None and not isinstance(task, str):
        return f"its task is {shown_value(task)}, not a task name"
    if source not in SOURCES:
        return f"its source is {shown_value(source)}, not one of {', '.join(SOURCES)}"
    if not all(isinstance(t, int | float) and not isinstance(t, bool) for t in (created, updated)):
        return f"its times are {shown_value(created)} and {shown_value(updated)}, not times"
    return None
