"""The Recordings tab's timeline strips, drawn without a browser: each mark lands in its row at its frames."""

from __future__ import annotations

import numpy as np

from hulc2_app.ui import timeline
from hulc2_app.ui.images import BLUE, GREEN, ORANGE, RED
from hulc2_app.ui.recordings import contradictions, overlap_share
from hulc2_app.ui.timeline import Marks, TaskSpan

EVENTS = [
    {"frame": 10, "kind": "gripper_close"},
    {"frame": 40, "kind": "gripper_open"},
    {"frame": 59, "kind": "task", "task": "lift_red_block_table", "start_frame": 0, "end_frame": 59, "success": True},
    {"frame": 150, "kind": "gripper_close"},
    {"frame": 199, "kind": "task", "task": "open_drawer", "start_frame": 120, "end_frame": 199, "success": False},
    {"frame": 205, "kind": "instruction", "text": "open the drawer"},
]


def _row(image: np.ndarray, name: str) -> np.ndarray:
    top, bottom = timeline._ROWS[name]
    return image[(top + bottom) // 2]


def _is(pixels: np.ndarray, color: str) -> np.ndarray:
    return np.all(pixels == timeline.rgb(color), axis=-1)


def test_events_become_task_spans_and_gripper_closures():
    tasks, closed = timeline.event_marks(EVENTS, 300)
    assert tasks == [TaskSpan("lift_red_block_table", 0, 59, True), TaskSpan("open_drawer", 120, 199, False)]
    assert closed == [(10, 40), (150, 299)], "a gripper still closed at the end stays closed to the last frame"


def test_events_of_another_shape_are_left_out():
    """A file from elsewhere may hold any JSON as an event: what is not one of this app's is left out, never raised."""
    odd = [[1, 2], "text", None, {"kind": "task"}, {"frame": "abc", "kind": "gripper_close"}, {"frame": None},
           {"frame": 5, "kind": "task", "end_frame": "x"}, {"frame": True, "kind": "gripper_close"},
           {"frame": 3, "kind": "task", "start_frame": [0]}, {"frame": 2.5, "kind": "gripper_open"}]
    assert timeline.event_marks([*odd, *EVENTS], 300) == timeline.event_marks(EVENTS, 300)


def test_each_mark_is_drawn_in_its_row_at_its_frames():
    tasks, closed = timeline.event_marks(EVENTS, 300)
    marks = Marks(300, tasks, closed, annotations=[(30, 59)], window=(120, 167), cursor=250)
    image = timeline.draw(marks, width=300)  # one column a frame
    assert image.shape == (timeline.HEIGHT, 300, 3) and image.dtype == np.uint8
    done, failed = _is(_row(image, "tasks"), GREEN), _is(_row(image, "tasks"), ORANGE)
    assert done[:59].all() and not done[60:].any(), "the done task over its frames, its end a tick"
    assert failed[120:199].all() and not failed[:120].any()
    assert np.flatnonzero(_is(_row(image, "annotations"), BLUE)).tolist() == list(range(30, 60))
    assert np.flatnonzero(_is(_row(image, "window"), timeline.SELECTED)).tolist() == list(range(120, 168))
    gripper = _is(_row(image, "gripper"), RED)
    assert gripper[10:41].all() and not gripper[41:150].any() and gripper[150:249].all()
    cursor = np.flatnonzero(_is(image[:, :, :], timeline.CURSOR).all(axis=0))
    assert cursor.tolist() == [249, 250], "the frame on show is a line across every row"


def test_a_short_window_on_a_long_recording_fills_the_zoomed_strip():
    """A 62-frame window in 5252 frames is 6 px of the strip; zoomed, it is two thirds of it."""
    window = (2000, 2061)
    marks = Marks(5252, window=window, cursor=2030)
    whole = _is(_row(timeline.draw(marks), "window"), timeline.SELECTED).sum()
    assert timeline.needs_zoom(window, 5252) and whole <= 7
    lo, hi = timeline.zoom_range(window, 5252)
    zoomed = _is(_row(timeline.draw(marks, lo, hi), "window"), timeline.SELECTED).mean()
    assert lo < 2000 and hi > 2062 and zoomed > 0.6
    assert timeline.zoom_range((0, 61), 70) == (0, 70), "kept inside the recording"
    assert not timeline.needs_zoom((0, 47), 100)


def test_a_mark_of_one_frame_stays_visible_on_a_long_recording():
    image = timeline.draw(Marks(100_000, annotations=[(5000, 5000)]))
    assert _is(_row(image, "annotations"), BLUE).sum() == 1


def test_contradictions_say_what_disagrees_and_what_to_do():
    from hulc2_app.annotate.rows import Window
    from hulc2_app.ui.judge import Judgement

    other = Window(7, "rec", 100, 160, "open the drawer", None, "human", 0.0, 0.0)
    assert overlap_share((100, 160), (120, 200)) == 41 / 61
    assert "no task done in frames 0-47" in contradictions((0, 47), "lift it", [], None, [])[0]
    [wrong] = contradictions((0, 47), "open the drawer", ["lift_red_block_table"], Judgement("open_drawer", "catalog"), [])
    assert "lift_red_block_table" in wrong and "open_drawer" in wrong and "reword" in wrong
    [overlap] = contradictions((110, 150), "lift the red block", None, None, [other])
    assert "#7" in overlap and "open the drawer" in overlap and "update that one" in overlap
    assert contradictions((110, 150), "Open  the drawer", None, None, [other]) == [], "the same words: no clash"
    assert contradictions((0, 47), "lift", ["lift_red_block_table"], Judgement("lift_red_block_table", "nearest",
                                                                                 "lift the red block", 0.8), []) == []
