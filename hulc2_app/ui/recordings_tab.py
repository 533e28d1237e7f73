"""Recordings tab: browse recordings, review them (timeline, playback, the recorded scene in the 3D view), pick a
window and annotate it with language (contradictions with the oracle or other windows are confirmed first)."""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import threading
from collections.abc import Iterator

import numpy as np
import viser

from hulc2_app.errors import Hulc2Error
from hulc2_app.record.reader import Recording
from hulc2_app.ui import timeline
from hulc2_app.ui.data_panel import coverage_of_target
from hulc2_app.ui.errors import UserError, notify_error
from hulc2_app.ui.images import ORANGE, dot, mark
from hulc2_app.ui.recordings import FrameLabel, RecordingRow, RecordingsController
from hulc2_app.ui.replay import Playback, ViewerCopy, recorded_lights
from hulc2_app.ui.scene_view import SceneView
from hulc2_app.untrusted import markdown_text
from hulc2_app.wording import plural

POLL_S = 1.0  # how often the store is checked for writes from elsewhere (another tab, the command line)
# Hotkeys: keys viser's camera leaves alone (it takes W A S D Q E and the arrows) and no other tab binds.
PLAY_KEY, START_KEY, END_KEY = "P", "B", "N"


def summary_text(recording: Recording, coverage: dict) -> str:
    """The open recording in one line: its length, its annotations and coverage, and what recovery dropped (its id
    is the file's text: shown as text)."""
    return (
        f"**{markdown_text(recording.recording_id)}** · {plural(len(recording), 'frame')} · "
        f"{len(recording) / recording.control_hz:.1f} s · {plural(coverage['windows'], 'annotated window')} · "
        f"{100 * coverage['share_covered']:.0f}% of frames covered"
        + (" · recovered" if recording.summary.recovered else "")
        + "".join(f" · frames {a}-{a + n - 1} were unreadable and dropped" for a, n in recording.lost)
        + (f" · recorded at {rate:.1f} Hz real time" if (rate := recording.summary.real_rate_hz)
           and rate < 0.95 * recording.control_hz else "")
    )


def warning_text(problems: list[str]) -> str:
    """The contradictions found before saving, as the tab shows them above "Save anyway" (as text: they quote the
    store's annotations)."""
    return f"{dot(ORANGE)} **Not saved yet.** " + " ".join(markdown_text(p) for p in problems)


class RecordingsTab:
    def __init__(self, server: viser.ViserServer, controller: RecordingsController, view: SceneView) -> None:
        self.server = server
        self.controller = controller
        self.view = view
        self.rows: dict[str, RecordingRow] = {}
        self._quiet = threading.local()  # set while the tab itself changes options: their callbacks stay out
        self._open_path: str | None = None
        refresh = server.gui.add_button("Refresh list")
        refresh.on_click(lambda event: self.refresh(event.client))
        self.choice = server.gui.add_dropdown("Recording", options=("(none)",))
        self.choice.on_update(lambda event: self._open(event.client))
        self.summary = server.gui.add_markdown("No recording open.")
        self.coverage = server.gui.add_progress_bar(0.0, color="teal")

        # Review: the frame, the timeline under it, playback and the recorded scene in the 3D view.
        self.frame = server.gui.add_slider("Frame", min=0, max=1, step=1, initial_value=0, disabled=True)
        self.frame.on_update(self._frame_moved)
        self.timeline = server.gui.add_image(timeline.draw(timeline.Marks(1)), label="timeline", format="png")
        self.zoom = server.gui.add_image(timeline.draw(timeline.Marks(1)), label="window", format="png", visible=False)
        server.gui.add_markdown(timeline.legend())
        self.play_button = server.gui.add_button("Play", disabled=True, hint=f"hotkey {PLAY_KEY}")
        self.play_button.on_click(lambda event: self.toggle_play(event.client))
        self.review = server.gui.add_checkbox(
            "Show recording in 3D view", False,
            hint="the 3D view shows the recorded scene at this frame; off: the live scene. On when you scrub or play")
        self.review.on_update(lambda event: self._review_changed(event.client))
        self._viewer = ViewerCopy(view.scene.mj_model)
        self._review_lock = threading.Lock()
        self._review_pending = False  # the first scrub or play of an opened recording turns the review on
        self._playback: Playback | None = None
        self._marks = timeline.Marks(1)
        blank = np.zeros((84, 84, 3), np.uint8)
        self.static_image = server.gui.add_image(np.zeros((200, 200, 3), np.uint8), label="static camera")
        self.gripper_image = server.gui.add_image(blank, label="gripper camera")

        # The window: a multi-slider and its numbers, kept in step.
        self.window = server.gui.add_multi_slider("Window", min=0, max=1, step=1, initial_value=(0, 1), disabled=True)
        self.window.on_update(lambda event: self._window_moved(event.client))
        self.start_input = server.gui.add_number("Window start", 0, min=0, max=1, step=1, disabled=True)
        self.end_input = server.gui.add_number("Window end", 1, min=0, max=1, step=1, disabled=True)
        for handle in (self.start_input, self.end_input):
            handle.on_update(lambda event: self._numbers_changed())
        set_start = server.gui.add_button("Set start", hint=f"to the frame on show; hotkey {START_KEY}")
        set_start.on_click(lambda event: self.set_window_edge("start"))
        set_end = server.gui.add_button("Set end", hint=f"to the frame on show; hotkey {END_KEY}")
        set_end.on_click(lambda event: self.set_window_edge("end"))

        self._last_suggestion = ""
        suggest = server.gui.add_button("Suggest from oracle")
        suggest.on_click(lambda event: self._suggest(event.client))
        self.suggestion = server.gui.add_markdown("")
        self.text = server.gui.add_text("Instruction", initial_value="")
        self.text.on_update(lambda event: self._edited())
        save = server.gui.add_button("Save annotation", color="green")
        save.on_click(lambda event: self._save(event.client))
        self.warning = server.gui.add_markdown("", visible=False)
        self.save_anyway = server.gui.add_button("Save anyway", color="orange", visible=False)
        self.save_anyway.on_click(lambda event: self._save(event.client, confirmed=True))
        self._pending: tuple[int, int, str] | None = None  # the window and text the warning is about
        self.existing = server.gui.add_dropdown("Annotations", options=("(none)",))
        self.existing.on_update(lambda event: self._select_annotation())
        update = server.gui.add_button("Update annotation")
        update.on_click(lambda event: self._update(event.client))
        delete = server.gui.add_button("Delete annotation", color="red")
        delete.on_click(lambda event: self._delete(event.client))
        self._task: str | None = None
        self._windows: dict[str, int] = {}
        self._labels: dict[int, FrameLabel] = {}
        for key, step in (("K", 1), ("J", -1)):
            server.gui.add_command(f"Frame {'+' if step > 0 else '-'}1", hotkey=key).on_trigger(
                lambda event, s=step: self._step_frame(s))
        for key, step in (("L", 1), ("H", -1)):
            server.gui.add_command(f"{'Next' if step > 0 else 'Previous'} annotation", hotkey=key).on_trigger(
                lambda event, s=step: self._step_window(s))
        server.gui.add_command("Play/pause recording", hotkey=PLAY_KEY).on_trigger(
            lambda event: self.toggle_play(event.client))
        server.gui.add_command("Window start at this frame", hotkey=START_KEY).on_trigger(
            lambda event: self.set_window_edge("start"))
        server.gui.add_command("Window end at this frame", hotkey=END_KEY).on_trigger(
            lambda event: self.set_window_edge("end"))
        self.refresh(None)
        self._closed = threading.Event()
        self._revision = controller.store.revision()
        threading.Thread(target=self._watch_store, name="recordings-poll", daemon=True).start()

    def close(self) -> None:
        """Stop playback and the store's poll."""
        self._closed.set()
        self._stop_playback()

    @contextlib.contextmanager
    def _quietly(self) -> Iterator[None]:
        """Changes made inside (options, values) do not run the callbacks that follow a user's choice."""
        self._quiet.on = True
        try:
            yield
        finally:
            self._quiet.on = False

    @property
    def _is_quiet(self) -> bool:
        return getattr(self._quiet, "on", False)

    # ---------------------------------------------------------------- list
    def refresh(self, client, open_chosen: bool = True) -> None:
        """The list again, its counts current; the open recording stays chosen (and is not reopened). A recording
        the new options choose instead is opened (open_chosen), as a choice in the browser would be."""
        rows = self.controller.recordings()
        self.rows = {row.label: row for row in rows}
        shown = next((label for label, row in self.rows.items() if str(row.summary.path) == self._open_path),
                     self.choice.value)
        with self._quietly():
            self.choice.options = tuple(self.rows) or ("(none)",)
            if shown in self.rows:
                self.choice.value = shown
        row = self.rows.get(self.choice.value)
        if open_chosen and row is not None and str(row.summary.path) != self._open_path:
            self._open(client)

    def current_frame(self) -> int | None:
        """The frame on show, or None when no recording is open."""
        return int(self.frame.value) if self.controller.recording_open else None

    def select_newest(self) -> None:
        self.refresh(None)
        if self.rows:
            self.choice.value = next(iter(self.rows))

    def _open(self, client) -> None:
        if self._is_quiet:
            return
        row = self.rows.get(self.choice.value)
        if row is None:
            return
        self._stop_playback()
        try:  # a damaged file, or one this app did not write, is refused with why (and marked in the list)
            recording = self.controller.open_recording(row.summary.path)
        except Hulc2Error as exc:
            notify_error(client, exc)
            self.refresh(client, open_chosen=False)
            return
        self._open_path = str(row.summary.path)
        n = len(recording)
        tasks, closed = timeline.event_marks(self.controller.events, n)
        self._marks = timeline.Marks(n, tasks, closed)
        # What the last recording's annotation left behind does not belong to this one.
        self.text.value, self._last_suggestion, self.suggestion.content = "", "", ""
        self._clear_warning()
        self._review_pending = self.controller.scene_problem is None
        if self.controller.scene_problem is not None:
            self.review.value = False
            notify_error(client, UserError(self.controller.scene_problem))
        with self._quietly():
            self.frame.max = max(n - 1, 1)
            self.frame.value = 0
            for handle in (self.window, self.start_input, self.end_input):
                handle.max = max(n - 1, 1)
            self.window.value = (0, min(n - 1, 47))
        for handle in (self.frame, self.window, self.start_input, self.end_input, self.play_button):
            handle.disabled = False
        self._refresh_annotations()
        self._window_moved(client)
        self._show_frame(client)

    # ---------------------------------------------------------------- frames
    def _frame_moved(self, event: viser.GuiEvent) -> None:
        if self._is_quiet:
            return
        if event.client is not None:  # the user scrubbed: a review
            self._begin_review()
        self._show_frame(event.client)

    def _show_frame(self, client) -> None:
        if not self.controller.recording_open:
            return
        index = int(self.frame.value)
        try:
            frame = self.controller.frame(index)
        except Hulc2Error as exc:
            notify_error(client, exc)
            return
        static, gripper = frame["rgb_static"], frame["rgb_gripper"]
        label = self._labels.get(index)
        if label is not None:  # the affordance label of this frame: where the gripper will close
            static = mark(static, label.static_uv)
            gripper = mark(gripper, label.gripper_uv)
        self.static_image.image = static
        self.gripper_image.image = gripper
        self._draw_timeline()
        if self.review.value:
            self._show_recorded(frame)

    def _show_recorded(self, frame: dict) -> None:
        """The frame's recorded scene in the 3D view, restored in the viewer copy (never the live sim's data)."""
        with self._review_lock:
            if not self.review.value:  # turned off meanwhile
                return
            try:
                data = self._viewer.restore(frame["state"])
            except Hulc2Error:
                return  # said once when the recording was opened
            self.view.show_recorded(data, recorded_lights(frame["scene_obs"]))

    def _begin_review(self) -> None:
        if self._review_pending:
            self._review_pending = False
            self.review.value = True

    def show_live(self) -> None:
        """The live scene in the 3D view again (the review toggle off)."""
        self.review.value = False

    def _review_changed(self, client) -> None:
        if self.review.value and self.controller.scene_problem is not None:
            notify_error(client, UserError(self.controller.scene_problem))
            self.review.value = False
            return
        if self.review.value and self.controller.recording_open:
            try:
                self._show_recorded(self.controller.frame(int(self.frame.value), images=False))
            except Hulc2Error as exc:
                notify_error(client, exc)
        elif not self.review.value:
            with self._review_lock:
                self.view.show_live()

    def _draw_timeline(self) -> None:
        """Both strips with the current window and frame (a small array each: cheap at the playback rate)."""
        window = tuple(int(v) for v in self.window.value) if self.controller.recording_open else None
        marks = dataclasses.replace(self._marks, window=window, cursor=int(self.frame.value))
        self.timeline.image = timeline.draw(marks)
        zoomed = window is not None and timeline.needs_zoom(window, marks.frames)
        if zoomed:
            lo, hi = timeline.zoom_range(window, marks.frames)
            self.zoom.image = timeline.draw(marks, lo, hi)
            self.zoom.label = f"window, frames {lo}-{hi - 1}"
        self.zoom.visible = zoomed

    def _step_frame(self, step: int) -> None:
        self._begin_review()
        self.frame.value = int(np.clip(self.frame.value + step, 0, self.frame.max))

    def _step_window(self, step: int) -> None:
        keys = list(self._windows)
        if not keys:
            return
        index = keys.index(self.existing.value) if self.existing.value in keys else -1
        self.existing.value = keys[(index + step) % len(keys)]

    # ---------------------------------------------------------------- playback
    @property
    def playing(self) -> bool:
        return self._playback is not None and self._playback.playing

    def toggle_play(self, client) -> None:
        """Play the open recording from the frame on show at its rate, or pause it."""
        if self.playing:
            self._stop_playback()
            return
        if not self.controller.recording_open:
            notify_error(client, UserError("open a recording first"))
            return
        if int(self.frame.value) >= self.frame.max:  # at the end: from the start again
            self.frame.value = 0
        self._begin_review()
        self.play_button.label = "Pause"
        self._playback = Playback(self._advance, self.controller.opened.control_hz, on_end=self._playback_ended).start()

    def _advance(self, frames: int) -> bool:
        """Some frames on; False at the last frame (playback stops there)."""
        if int(self.frame.value) >= self.frame.max:
            return False
        self.frame.value = min(int(self.frame.value) + frames, int(self.frame.max))
        return True

    def _playback_ended(self) -> None:
        self.play_button.label = "Play"

    def _stop_playback(self) -> None:
        if self._playback is not None:
            self._playback.stop()

    # ---------------------------------------------------------------- the window
    def _window_moved(self, client) -> None:
        self._edited()
        start, end = (int(v) for v in self.window.value)
        with self._quietly():
            self.start_input.value, self.end_input.value = start, end
        if self.controller.recording_open:
            self._draw_timeline()
        self._suggest(client, only_if_untouched=True)

    def _numbers_changed(self) -> None:
        if self._is_quiet or not self.controller.recording_open:
            return
        self._set_window(int(self.start_input.value), int(self.end_input.value))

    def _set_window(self, start: int, end: int) -> None:
        """The window as asked, kept inside the recording with its start before its end; the numbers follow it."""
        last = int(self.window.max)
        start = int(np.clip(start, 0, last - 1))
        end = int(np.clip(end, start + 1, last))
        if (start, end) == tuple(int(v) for v in self.window.value):
            with self._quietly():  # the numbers may have been clipped
                self.start_input.value, self.end_input.value = start, end
            return
        self.window.value = (start, end)

    def set_window_edge(self, edge: str) -> None:
        """Move the window's start or end to the frame on show (the other edge moves only if it must)."""
        if not self.controller.recording_open:
            return
        frame = int(self.frame.value)
        start, end = (int(v) for v in self.window.value)
        if edge == "start":
            self._set_window(min(frame, int(self.window.max) - 1), max(end, frame + 1))
        else:
            self._set_window(min(start, max(frame - 1, 0)), max(frame, 1))

    # ---------------------------------------------------------------- annotation
    def _suggest(self, client, only_if_untouched: bool = False) -> None:
        """The oracle's task for the window; its paraphrase becomes the text unless the user typed one."""
        if not self.controller.recording_open or self.controller.scene_problem is not None:
            return
        start, end = (int(v) for v in self.window.value)
        try:
            task, text = self.controller.suggest(start, end)
        except Hulc2Error as exc:
            if not only_if_untouched:
                notify_error(client, exc)
            return
        self._task = task
        self.suggestion.content = ("The oracle sees no completed task in this window." if task is None
                                   else f"Oracle: **{task}**")
        untouched = self.text.value in ("", self._last_suggestion)
        if task is not None and (untouched or not only_if_untouched):
            self.text.value = text
            self._last_suggestion = text

    def _save(self, client, confirmed: bool = False) -> None:
        """Save the window, unless something contradicts it: then say what, and save that window and text on
        "Save anyway" (a change to either takes the warning away, so the button always means what it says)."""
        if confirmed and self._pending is None:
            return
        start, end, text = self._pending if confirmed else (*(int(v) for v in self.window.value), self.text.value)
        try:
            if not confirmed:
                problems = self.controller.check_annotation(start, end, text)
                if problems:
                    self._pending = (start, end, text)
                    self.warning.content = warning_text(problems)
                    self.warning.visible = self.save_anyway.visible = True
                    return
            window = self.controller.save_annotation(start, end, text, self._task)
        except Hulc2Error as exc:
            notify_error(client, exc)
            return
        self._clear_warning()
        if client is not None:
            client.add_notification("Annotation saved", f"{window.start_frame}-{window.end_frame}: {window.text}",
                                    color="green", auto_close_seconds=4.0)
        self._refresh_annotations(select=window.id)
        self.refresh(client)

    def _edited(self) -> None:
        """The window or the text changed: a warning about the old ones no longer applies."""
        start, end = (int(v) for v in self.window.value)
        if self._pending is not None and self._pending != (start, end, self.text.value):
            self._clear_warning()

    def _clear_warning(self) -> None:
        self._pending = None
        self.warning.visible = self.save_anyway.visible = False

    def _selected_id(self) -> int | None:
        return self._windows.get(self.existing.value)

    def _select_annotation(self) -> None:
        window_id = self._selected_id()
        if window_id is None or self._is_quiet:
            return
        window = self.controller.annotation(window_id)
        self.window.value = (window.start_frame, window.end_frame)
        self.text.value = window.text
        self.frame.value = window.start_frame

    def _update(self, client) -> None:
        window_id = self._selected_id()
        if window_id is None:
            notify_error(client, UserError("pick an annotation to update"))
            return
        start, end = (int(v) for v in self.window.value)
        try:
            self.controller.update_annotation(window_id, start, end, self.text.value)
        except Hulc2Error as exc:
            notify_error(client, exc)
            return
        self._refresh_annotations(select=window_id)
        self.refresh(client)

    def _delete(self, client) -> None:
        window_id = self._selected_id()
        if window_id is None:
            notify_error(client, UserError("pick an annotation to delete"))
            return
        try:
            self.controller.delete_annotation(window_id)
        except Hulc2Error as exc:
            notify_error(client, exc)
        self._refresh_annotations()
        self.refresh(client)

    def _refresh_annotations(self, select: int | None = None) -> None:
        """The open recording's windows, labels, summary and timeline as the store has them now; the chosen
        annotation stays chosen (`select` chooses another)."""
        if not self.controller.recording_open:
            return
        windows = self.controller.annotations()
        self._labels = self.controller.frame_labels()
        keep = self._selected_id()
        self._windows = {f"#{w.id} {w.start_frame}-{w.end_frame}: {w.text[:40]}": w.id for w in windows}
        chosen = next((k for k, v in self._windows.items() if v == (keep if select is None else select)), None)
        with self._quietly():
            self.existing.options = tuple(self._windows) or ("(none)",)
            if chosen is not None:
                self.existing.value = chosen
        if select is not None and chosen is not None:
            self._select_annotation()
        self._marks = dataclasses.replace(self._marks, annotations=[(w.start_frame, w.end_frame) for w in windows])
        self._draw_timeline()
        cov = self.controller.coverage()
        self.summary.content = summary_text(self.controller.opened, cov) + (
            f"\n\n{dot(ORANGE)} {markdown_text(self.controller.scene_problem)}" if self.controller.scene_problem else "")
        self.coverage.value = float(min(100.0, 100.0 * coverage_of_target(cov["windows"], cov["frames"])))

    def _watch_store(self) -> None:
        """Refresh the list and the annotations when any process writes the store (polled: SQLite has no
        cross-process notification)."""
        while not self._closed.wait(POLL_S):
            try:
                revision = self.controller.store.revision()
                if revision != self._revision:
                    self._revision = revision
                    self.refresh(None)
                    self._refresh_annotations()
            except Hulc2Error:
                continue  # a recording deleted while open, say: the next user action says so
            except Exception:  # noqa: BLE001 - a failed refresh must not end the watching
                logging.getLogger(__name__).exception("refreshing the Recordings tab failed")
