"""The Recordings tab's timeline: a recording's tasks, gripper closures, annotated windows, the selected window and
the frame on show, drawn as a small RGB strip (viser 1.1.1's sliders cannot show marks set after they are made).

The drawing is pure numpy over spans (no per-pixel Python), so it is redrawn on every frame move, and the same
function draws the zoomed strip around the selected window from a frame range.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from hulc2_app.ui.images import BLUE, GREEN, GREY, ORANGE, RED

WIDTH, HEIGHT = 480, 40  # about the sidebar's width: rows stay a few pixels tall when the browser scales it
BACKGROUND = "#f1f3f5"
SELECTED = "#fab005"  # yellow: the window the sliders hold
CURSOR = "#212529"  # near black: the frame on show
ZOOM_MARGIN = 0.25  # the zoomed strip shows the window and a quarter of its length on each side
ZOOM_BELOW = 0.25  # a zoomed strip is worth showing while the window covers less than this share of the recording

# Rows (top, bottom) in a strip of HEIGHT px: tasks, annotated windows, the selected window, the gripper closed.
_ROWS = {"tasks": (0, 13), "annotations": (14, 23), "window": (24, 32), "gripper": (33, 40)}


@dataclass(frozen=True)
class TaskSpan:
    """A task the recording's events say was attempted over frames start..end (inclusive)."""

    task: str
    start: int
    end: int
    success: bool


@dataclass(frozen=True)
class Marks:
    """What a timeline shows, in frames of the recording (spans inclusive)."""

    frames: int
    tasks: Sequence[TaskSpan] = ()
    gripper_closed: Sequence[tuple[int, int]] = ()
    annotations: Sequence[tuple[int, int]] = ()
    window: tuple[int, int] | None = None
    cursor: int | None = None


def rgb(color: str) -> np.ndarray:
    """'#rrggbb' -> uint8 RGB."""
    return np.array([int(color[i:i + 2], 16) for i in (1, 3, 5)], np.uint8)


def event_marks(events: Iterable[dict], frames: int) -> tuple[list[TaskSpan], list[tuple[int, int]]]:
    """The task spans and the gripper's closed spans in a recording's events (recorder.event's kinds:
    "task" with start_frame/end_frame/success, "gripper_close" and "gripper_open" at their frame).
    A gripper closed at the end stays closed to the last frame. An event of another shape (a file from elsewhere
    holds any JSON) is left out."""
    tasks, closed, since = [], [], None
    readable = [e for e in events if isinstance(e, dict) and _frame(e.get("frame")) is not None]
    for event in sorted(readable, key=lambda e: e["frame"]):
        kind, frame = event.get("kind"), event["frame"]
        if kind == "task":
            end = _frame(event.get("end_frame", frame))
            start = _frame(event.get("start_frame", end))
            if start is not None and end is not None:
                tasks.append(TaskSpan(str(event.get("task")), start, end, bool(event.get("success", True))))
        elif kind == "gripper_close" and since is None:
            since = frame
        elif kind == "gripper_open" and since is not None:
            closed.append((since, frame))
            since = None
    if since is not None:
        closed.append((since, frames - 1))
    return tasks, closed


def _frame(value: object) -> int | None:
    """An event's frame number, None for anything else (a bool is no frame number)."""
    return value if isinstance(value, int) and not isinstance(value, bool) else None


def zoom_range(window: tuple[int, int], frames: int, margin: float = ZOOM_MARGIN) -> tuple[int, int]:
    """The frames lo..hi (hi exclusive) a zoomed strip shows: the window and `margin` of its length either side,
    kept inside the recording."""
    start, end = window
    pad = max(1, int(round(margin * (end - start + 1))))
    return max(0, start - pad), min(frames, end + 1 + pad)


def needs_zoom(window: tuple[int, int], frames: int) -> bool:
    """Whether the window is too narrow on the whole recording's strip to see (a zoomed strip helps)."""
    return (window[1] - window[0] + 1) < ZOOM_BELOW * frames


def _columns(spans: Sequence[tuple[int, int]], lo: int, hi: int, width: int) -> np.ndarray:
    """Which of `width` columns showing frames lo..hi-1 the inclusive spans cover (each at least one column)."""
    covered = np.zeros(width + 1, np.int32)
    if len(spans):
        s = np.asarray(spans, float).reshape(-1, 2)
        scale = width / max(hi - lo, 1)
        x0 = np.floor((s[:, 0] - lo) * scale)
        x1 = np.maximum(np.floor((s[:, 1] + 1 - lo) * scale), x0 + 1)
        keep = (x1 > 0) & (x0 < width)
        np.add.at(covered, np.clip(x0[keep], 0, width).astype(int), 1)
        np.add.at(covered, np.clip(x1[keep], 0, width).astype(int), -1)
    return np.cumsum(covered)[:width] > 0


def frame_column(frame: int, lo: int, hi: int, width: int = WIDTH) -> int:
    """The column a frame's left edge falls in on a strip showing frames lo..hi-1."""
    return int(np.floor((frame - lo) * width / max(hi - lo, 1)))


def draw(marks: Marks, lo: int = 0, hi: int | None = None, width: int = WIDTH) -> np.ndarray:
    """The strip (HEIGHT x width x 3, uint8) of frames lo..hi-1 (the whole recording by default): task rows green
    (done) or orange (failed), annotated windows blue, the selected window yellow, gripper closed red, the frame on
    show as a dark line across all rows."""
    hi = marks.frames if hi is None else hi
    image = np.empty((HEIGHT, width, 3), np.uint8)
    image[:] = rgb(BACKGROUND)
    rows = (
        ("tasks", [(t.start, t.end) for t in marks.tasks if t.success], GREEN),
        ("tasks", [(t.start, t.end) for t in marks.tasks if not t.success], ORANGE),
        ("annotations", list(marks.annotations), BLUE),
        ("window", [marks.window] if marks.window else [], SELECTED),
        ("gripper", list(marks.gripper_closed), RED),
    )
    for row, spans, color in rows:
        top, bottom = _ROWS[row]
        image[top:bottom, _columns(spans, lo, hi, width)] = rgb(color)
    # Each task's end (where the oracle judged it) as a darker tick, so back-to-back tasks stay apart.
    ends = _columns([(t.end, t.end) for t in marks.tasks], lo, hi, width)
    image[_ROWS["tasks"][0]:_ROWS["tasks"][1], ends] = rgb(GREY)
    if marks.cursor is not None and lo <= marks.cursor < hi:
        x = frame_column(marks.cursor, lo, hi, width)
        image[:, max(x - 1, 0):min(x + 1, width)] = rgb(CURSOR)
    return image


def swatch(color: str) -> str:
    """A small square of a colour drawn by CSS, for the legend (the strips' marks are bars, not status dots)."""
    return (f'<span class="timeline-swatch" style="display:inline-block;width:0.9em;height:0.6em;'
            f'background:{color}"></span>')


def legend() -> str:
    """The strips' key, as markdown with CSS swatches (no emoji)."""
    items = ((GREEN, "task done"), (ORANGE, "task failed"), (GREY, "task end"), (BLUE, "annotated"),
             (SELECTED, "selected window"), (RED, "gripper closed"), (CURSOR, "frame on show"))
    return " &nbsp; ".join(f"{swatch(color)} {text}" for color, text in items)
