"""Recordings tab: browse recordings and open one; reviewing it (ui/recording_review.py) and annotating it
(ui/annotation_editor.py) are their own parts, composed here with the store's poll."""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import threading
from collections.abc import Iterator

import viser

from hulc2_app.errors import Hulc2Error
from hulc2_app.record.reader import Recording
from hulc2_app.ui.annotation_editor import AnnotationEditor
from hulc2_app.ui.data_panel import coverage_of_target
from hulc2_app.ui.errors import UserError, notify_error
from hulc2_app.ui.images import ORANGE, dot
from hulc2_app.ui.recording_review import RecordingReview
from hulc2_app.ui.recordings import RecordingRow, RecordingsController
from hulc2_app.ui.scene_view import SceneView
from hulc2_app.untrusted import markdown_text
from hulc2_app.wording import plural

POLL_S = 1.0  # how often the store is checked for writes from elsewhere (another tab, the command line)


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


class RecordingsTab:
    """The list of recordings, the open one's summary and coverage, its review and its annotation."""

    def __init__(self, server: viser.ViserServer, controller: RecordingsController, view: SceneView) -> None:
        self.server = server
        self.controller = controller
        self.rows: dict[str, RecordingRow] = {}
        self._quiet = threading.local()  # set while the tab itself changes options: their callbacks stay out
        self._open_path: str | None = None
        refresh = server.gui.add_button("Refresh list")
        refresh.on_click(lambda event: self.refresh(event.client))
        self.choice = server.gui.add_dropdown("Recording", options=("(none)",))
        self.choice.on_update(lambda event: self._open(event.client))
        self.summary = server.gui.add_markdown("No recording open.")
        self.coverage = server.gui.add_progress_bar(0.0, color="teal")
        self.review = RecordingReview(server, controller, view, window=lambda: self.editor.span,
                                      quiet=lambda: self._is_quiet)
        self.editor = AnnotationEditor(server, controller, self.review, quiet=self._quietly,
                                       is_quiet=lambda: self._is_quiet, on_saved=self._store_changed)
        self.refresh(None)
        self._closed = threading.Event()
        self._revision = controller.store.revision()
        threading.Thread(target=self._watch_store, name="recordings-poll", daemon=True).start()

    def close(self) -> None:
        """Stop playback and the store's poll."""
        self._closed.set()
        self.review.stop_playback()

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
        return self.review.index if self.controller.recording_open else None

    def select_newest(self) -> None:
        self.refresh(None)
        if self.rows:
            self.choice.value = next(iter(self.rows))

    def show_live(self) -> None:
        """The live scene in the 3D view again (the review toggle off)."""
        self.review.show_live()

    def _open(self, client) -> None:
        if self._is_quiet:
            return
        row = self.rows.get(self.choice.value)
        if row is None:
            return
        self.review.stop_playback()
        try:  # a damaged file, or one this app did not write, is refused with why (and marked in the list)
            recording = self.controller.open_recording(row.summary.path)
        except Hulc2Error as exc:
            notify_error(client, exc)
            self.refresh(client, open_chosen=False)
            return
        self._open_path = str(row.summary.path)
        with self._quietly():
            self.review.opened(len(recording))
            self.editor.opened(len(recording))
        if self.controller.scene_problem is not None:
            notify_error(client, UserError(self.controller.scene_problem))
        self._refresh_annotations()
        self.editor.window_moved(client)
        self.review.show_frame(client)

    def _store_changed(self, client, select: int | None) -> None:
        """The editor saved, updated or deleted an annotation: what the tab shows follows the store."""
        self._refresh_annotations(select=select)
        self.refresh(client)

    def _refresh_annotations(self, select: int | None = None) -> None:
        """The open recording's windows, labels, summary and timeline as the store has them now; the chosen
        annotation stays chosen (`select` chooses another)."""
        if not self.controller.recording_open:
            return
        self.review.labels = self.controller.frame_labels()
        windows = self.editor.refresh(select)
        self.review.marks = dataclasses.replace(self.review.marks,
                                                annotations=[(w.start_frame, w.end_frame) for w in windows])
        self.review.draw_timeline()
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
