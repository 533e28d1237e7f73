"""Annotating the open recording in the Recordings tab: the window (a multi-slider, its numbers, its edges set to
the frame on show), the oracle's suggestion, the instruction and saving it (contradictions with the oracle or other
windows are confirmed first), and the recording's annotations to pick, update or delete."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import viser

from hulc2_app.errors import Hulc2Error
from hulc2_app.ui.errors import UserError, notify_error
from hulc2_app.ui.images import ORANGE, dot
from hulc2_app.ui.recording_review import RecordingReview
from hulc2_app.ui.recordings import RecordingsController
from hulc2_app.untrusted import markdown_text

START_KEY, END_KEY = "B", "N"  # keys viser's camera leaves alone and no other tab binds


def warning_text(problems: list[str]) -> str:
    """The contradictions found before saving, as the tab shows them above "Save anyway" (as text: they quote the
    store's annotations)."""
    return f"{dot(ORANGE)} **Not saved yet.** " + " ".join(markdown_text(p) for p in problems)


class AnnotationEditor:
    """The window and its instruction; on_saved(client, window id to select) after the store changed (the tab
    refreshes what it shows, this editor's list through refresh())."""

    def __init__(self, server: viser.ViserServer, controller: RecordingsController, review: RecordingReview,
                 quiet: Callable[[], object], is_quiet: Callable[[], bool],
                 on_saved: Callable[[object, int | None], None]) -> None:
        self.controller = controller
        self.review = review
        self._quietly, self._is_quiet, self._on_saved = quiet, is_quiet, on_saved
        self.window = server.gui.add_multi_slider("Window", min=0, max=1, step=1, initial_value=(0, 1), disabled=True)
        self.window.on_update(lambda event: self.window_moved(event.client))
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
        for key, step in (("L", 1), ("H", -1)):
            server.gui.add_command(f"{'Next' if step > 0 else 'Previous'} annotation", hotkey=key).on_trigger(
                lambda event, s=step: self._step_window(s))
        server.gui.add_command("Window start at this frame", hotkey=START_KEY).on_trigger(
            lambda event: self.set_window_edge("start"))
        server.gui.add_command("Window end at this frame", hotkey=END_KEY).on_trigger(
            lambda event: self.set_window_edge("end"))

    @property
    def span(self) -> tuple[int, int]:
        """The window's first and last frame."""
        start, end = (int(v) for v in self.window.value)
        return start, end

    def opened(self, frames: int) -> None:
        """A recording of this many frames was opened: what the last one's annotation left behind goes, the window
        starts at its first 48 frames (call inside the tab's quiet changes)."""
        self.text.value, self._last_suggestion, self.suggestion.content = "", "", ""
        self.clear_warning()
        for handle in (self.window, self.start_input, self.end_input):
            handle.max = max(frames - 1, 1)
        self.window.value = (0, min(frames - 1, 47))
        for handle in (self.window, self.start_input, self.end_input):
            handle.disabled = False

    # ---------------------------------------------------------------- the window
    def window_moved(self, client) -> None:
        self._edited()
        start, end = self.span
        with self._quietly():
            self.start_input.value, self.end_input.value = start, end
        if self.controller.recording_open:
            self.review.draw_timeline()
        self._suggest(client, only_if_untouched=True)

    def _numbers_changed(self) -> None:
        if self._is_quiet() or not self.controller.recording_open:
            return
        self._set_window(int(self.start_input.value), int(self.end_input.value))

    def _set_window(self, start: int, end: int) -> None:
        """The window as asked, kept inside the recording with its start before its end; the numbers follow it."""
        last = int(self.window.max)
        start = int(np.clip(start, 0, last - 1))
        end = int(np.clip(end, start + 1, last))
        if (start, end) == self.span:
            with self._quietly():  # the numbers may have been clipped
                self.start_input.value, self.end_input.value = start, end
            return
        self.window.value = (start, end)

    def set_window_edge(self, edge: str) -> None:
        """Move the window's start or end to the frame on show (the other edge moves only if it must)."""
        if not self.controller.recording_open:
            return
        frame = self.review.index
        start, end = self.span
        if edge == "start":
            self._set_window(min(frame, int(self.window.max) - 1), max(end, frame + 1))
        else:
            self._set_window(min(start, max(frame - 1, 0)), max(frame, 1))

    def _step_window(self, step: int) -> None:
        keys = list(self._windows)
        if not keys:
            return
        index = keys.index(self.existing.value) if self.existing.value in keys else -1
        self.existing.value = keys[(index + step) % len(keys)]

    # ---------------------------------------------------------------- annotation
    def _suggest(self, client, only_if_untouched: bool = False) -> None:
        """The oracle's task for the window; its paraphrase becomes the text unless the user typed one."""
        if not self.controller.recording_open or self.controller.scene_problem is not None:
            return
        start, end = self.span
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
        start, end, text = self._pending if confirmed else (*self.span, self.text.value)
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
        self.clear_warning()
        if client is not None:
            client.add_notification("Annotation saved", f"{window.start_frame}-{window.end_frame}: {window.text}",
                                    color="green", auto_close_seconds=4.0)
        self._on_saved(client, window.id)

    def _edited(self) -> None:
        """The window or the text changed: a warning about the old ones no longer applies."""
        if self._pending is not None and self._pending != (*self.span, self.text.value):
            self.clear_warning()

    def clear_warning(self) -> None:
        self._pending = None
        self.warning.visible = self.save_anyway.visible = False

    def _selected_id(self) -> int | None:
        return self._windows.get(self.existing.value)

    def _select_annotation(self) -> None:
        window_id = self._selected_id()
        if window_id is None or self._is_quiet():
            return
        window = self.controller.annotation(window_id)
        self.window.value = (window.start_frame, window.end_frame)
        self.text.value = window.text
        self.review.frame.value = window.start_frame

    def _update(self, client) -> None:
        window_id = self._selected_id()
        if window_id is None:
            notify_error(client, UserError("pick an annotation to update"))
            return
        start, end = self.span
        try:
            self.controller.update_annotation(window_id, start, end, self.text.value)
        except Hulc2Error as exc:
            notify_error(client, exc)
            return
        self._on_saved(client, window_id)

    def _delete(self, client) -> None:
        window_id = self._selected_id()
        if window_id is None:
            notify_error(client, UserError("pick an annotation to delete"))
            return
        try:
            self.controller.delete_annotation(window_id)
        except Hulc2Error as exc:
            notify_error(client, exc)
        self._on_saved(client, None)

    def refresh(self, select: int | None = None) -> list:
        """The open recording's windows in the dropdown as the store has them now; the chosen annotation stays
        chosen (`select` chooses another). Returns the windows."""
        windows = self.controller.annotations()
        keep = self._selected_id()
        self._windows = {f"#{w.id} {w.start_frame}-{w.end_frame}: {w.text[:40]}": w.id for w in windows}
        chosen = next((k for k, v in self._windows.items() if v == (keep if select is None else select)), None)
        with self._quietly():
            self.existing.options = tuple(self._windows) or ("(none)",)
            if chosen is not None:
                self.existing.value = chosen
        if select is not None and chosen is not None:
            self._select_annotation()
        return windows
