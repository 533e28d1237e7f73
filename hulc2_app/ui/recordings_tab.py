"""Recordings tab: browse recordings, scrub frames, pick a window and annotate it with language."""

from __future__ import annotations

import numpy as np
import viser

from hulc2_app.errors import Hulc2Error
from hulc2_app.record.reader import Recording
from hulc2_app.ui.errors import UserError, notify_error
from hulc2_app.ui.images import mark
from hulc2_app.ui.recordings import FrameLabel, RecordingRow, RecordingsController
from hulc2_app.wording import plural

CALVIN_TARGET = 0.01  # windows per frame
MAX_MARKS = 40


def summary_text(recording: Recording, coverage: dict) -> str:
    """The open recording in one line: its length, its annotations and coverage, and what recovery dropped."""
    return (
        f"**{recording.recording_id}** · {plural(len(recording), 'frame')} · "
        f"{len(recording) / recording.control_hz:.1f} s · {plural(coverage['windows'], 'annotated window')} · "
        f"{100 * coverage['share_covered']:.0f}% of frames covered"
        + (" · recovered" if recording.summary.recovered else "")
        + "".join(f" · frames {a}-{a + n - 1} were unreadable and dropped" for a, n in recording.lost)
        + (f" · recorded at {rate:.1f} Hz real time" if (rate := recording.summary.real_rate_hz)
           and rate < 0.95 * recording.control_hz else "")
    )


class RecordingsTab:
    def __init__(self, server: viser.ViserServer, controller: RecordingsController) -> None:
        self.server = server
        self.controller = controller
        self.rows: dict[str, RecordingRow] = {}
        refresh = server.gui.add_button("Refresh list")
        refresh.on_click(lambda event: self.refresh(event.client))
        self.choice = server.gui.add_dropdown("Recording", options=("(none)",))
        self.choice.on_update(lambda event: self._open(event.client))
        self.summary = server.gui.add_markdown("No recording open.")
        self.coverage = server.gui.add_progress_bar(0.0, color="teal")
        self.frame = server.gui.add_slider("Frame", min=0, max=1, step=1, initial_value=0, disabled=True)
        self.frame.on_update(lambda event: self._show_frame(event.client))
        blank = np.zeros((84, 84, 3), np.uint8)
        self.static_image = server.gui.add_image(np.zeros((200, 200, 3), np.uint8), label="static camera")
        self.gripper_image = server.gui.add_image(blank, label="gripper camera")
        self.window = server.gui.add_multi_slider("Window", min=0, max=1, step=1, initial_value=(0, 1), disabled=True)
        self.window.on_update(lambda event: self._suggest(event.client, only_if_untouched=True))
        self._last_suggestion = ""
        suggest = server.gui.add_button("Suggest from oracle")
        suggest.on_click(lambda event: self._suggest(event.client))
        self.suggestion = server.gui.add_markdown("")
        self.text = server.gui.add_text("Instruction", initial_value="")
        save = server.gui.add_button("Save annotation", color="green")
        save.on_click(lambda event: self._save(event.client))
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
        self.refresh(None)

    # ---------------------------------------------------------------- list
    def refresh(self, client) -> None:
        rows = self.controller.recordings()
        self.rows = {row.label: row for row in rows}
        options = tuple(self.rows) or ("(none)",)
        current = self.choice.value
        self.choice.options = options
        if current in self.rows:
            self.choice.value = current

    def current_frame(self) -> int | None:
        """The frame on show, or None when no recording is open."""
        return int(self.frame.value) if self.controller.recording_open else None

    def select_newest(self) -> None:
        self.refresh(None)
        if self.rows:
            self.choice.value = next(iter(self.rows))

    def _open(self, client) -> None:
        row = self.rows.get(self.choice.value)
        if row is None:
            return
        if row.summary.damaged:
            notify_error(client, UserError(f"{row.label} is damaged ({row.summary.problem}); "
                                           "run `hulc2-app recover` on it"))
            return
        try:
            recording = self.controller.open_recording(row.summary.path)
        except Hulc2Error as exc:
            notify_error(client, exc)
            self.refresh(client)
            return
        n = len(recording)
        self.frame.max = max(n - 1, 1)
        self.frame.disabled = False
        self.frame.value = 0
        marks = [(e["frame"], e.get("task", e["kind"]).replace("_", " ")[:14]) for e in recording.events()
                 if e["kind"] == "task" or e["kind"] == "gripper_close"][:MAX_MARKS]
        self.frame.marks = tuple(marks) or None
        self.window.max = max(n - 1, 1)
        self.window.value = (0, min(n - 1, 47))
        self.window.disabled = False
        self._refresh_annotations()
        self._show_frame(client)

    # ---------------------------------------------------------------- frames
    def _show_frame(self, client) -> None:
        if not self.controller.recording_open:
            return
        try:
            frame = self.controller.frame(int(self.frame.value))
        except Hulc2Error as exc:
            notify_error(client, exc)
            return
        static, gripper = frame["rgb_static"], frame["rgb_gripper"]
        label = self._labels.get(int(self.frame.value))
        if label is not None:  # the affordance label of this frame: where the gripper will close
            static = mark(static, label.static_uv)
            gripper = mark(gripper, label.gripper_uv)
        self.static_image.image = static
        self.gripper_image.image = gripper

    def _step_frame(self, step: int) -> None:
        self.frame.value = int(np.clip(self.frame.value + step, 0, self.frame.max))

    def _step_window(self, step: int) -> None:
        keys = list(self._windows)
        if not keys:
            return
        index = keys.index(self.existing.value) if self.existing.value in keys else -1
        self.existing.value = keys[(index + step) % len(keys)]

    # ---------------------------------------------------------------- annotation
    def _suggest(self, client, only_if_untouched: bool = False) -> None:
        """The oracle's task for the window; its paraphrase becomes the text unless the user typed one."""
        if not self.controller.recording_open:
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

    def _save(self, client) -> None:
        start, end = (int(v) for v in self.window.value)
        try:
            window = self.controller.save_annotation(start, end, self.text.value, self._task)
        except Hulc2Error as exc:
            notify_error(client, exc)
            return
        if client is not None:
            client.add_notification("Annotation saved", f"{window.start_frame}-{window.end_frame}: {window.text}",
                                    color="green", auto_close_seconds=4.0)
        self._refresh_annotations(select=window.id)

    def _selected_id(self) -> int | None:
        return self._windows.get(self.existing.value)

    def _select_annotation(self) -> None:
        window_id = self._selected_id()
        if window_id is None:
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

    def _refresh_annotations(self, select: int | None = None) -> None:
        windows = self.controller.annotations()
        self._labels = self.controller.frame_labels()
        self._windows = {f"#{w.id} {w.start_frame}-{w.end_frame}: {w.text[:40]}": w.id for w in windows}
        self.existing.options = tuple(self._windows) or ("(none)",)
        if select is not None:
            self.existing.value = next(k for k, v in self._windows.items() if v == select)
        cov = self.controller.coverage()
        self.summary.content = summary_text(self.controller.opened, cov)
        self.coverage.value = float(min(100.0, 100.0 * cov["windows_per_frame"] / CALVIN_TARGET))

