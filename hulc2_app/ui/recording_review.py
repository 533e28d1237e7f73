"""Reviewing the open recording in the Recordings tab: the frame and its camera images (with its affordance label),
the timeline under them, playback at the recording's rate and the recorded scene in the 3D view."""

from __future__ import annotations

import dataclasses
import threading
from collections.abc import Callable

import numpy as np
import viser

from hulc2_app.errors import Hulc2Error
from hulc2_app.ui import timeline
from hulc2_app.ui.errors import UserError, notify_error
from hulc2_app.ui.images import mark
from hulc2_app.ui.recordings import FrameLabel, RecordingsController
from hulc2_app.ui.replay import Playback, ViewerCopy, recorded_lights
from hulc2_app.ui.scene_view import SceneView

# Hotkeys: keys viser's camera leaves alone (it takes W A S D Q E and the arrows) and no other tab binds.
PLAY_KEY = "P"


class RecordingReview:
    """The frame on show and everything drawn for it; `window()` says which window the timeline marks."""

    def __init__(self, server: viser.ViserServer, controller: RecordingsController, view: SceneView,
                 window: Callable[[], tuple[int, int] | None], quiet: Callable[[], bool]) -> None:
        self.controller = controller
        self.view = view
        self._window = window
        self._is_quiet = quiet
        self.frame = server.gui.add_slider("Frame", min=0, max=1, step=1, initial_value=0, disabled=True)
        self.frame.on_update(self._frame_moved)
        self.timeline = server.gui.add_image(timeline.draw(timeline.Marks(1)), label="timeline", format="png")
        self.zoom = server.gui.add_image(timeline.draw(timeline.Marks(1)), label="window", format="png", visible=False)
        server.gui.add_markdown(timeline.legend())
        self.play_button = server.gui.add_button("Play", disabled=True, hint=f"hotkey {PLAY_KEY}")
        self.play_button.on_click(lambda event: self.toggle_play(event.client))
        self.in_3d = server.gui.add_checkbox(
            "Show recording in 3D view", False,
            hint="the 3D view shows the recorded scene at this frame; off: the live scene. On when you scrub or play")
        self.in_3d.on_update(lambda event: self._review_changed(event.client))
        self._viewer = ViewerCopy(view.scene.mj_model)
        self._review_lock = threading.Lock()
        self._review_pending = False  # the first scrub or play of an opened recording turns the review on
        self._playback: Playback | None = None
        self.marks = timeline.Marks(1)
        self.labels: dict[int, FrameLabel] = {}
        self.static_image = server.gui.add_image(np.zeros((200, 200, 3), np.uint8), label="static camera")
        self.gripper_image = server.gui.add_image(np.zeros((84, 84, 3), np.uint8), label="gripper camera")
        for key, step in (("K", 1), ("J", -1)):
            server.gui.add_command(f"Frame {'+' if step > 0 else '-'}1", hotkey=key).on_trigger(
                lambda event, s=step: self.step_frame(s))
        server.gui.add_command("Play/pause recording", hotkey=PLAY_KEY).on_trigger(
            lambda event: self.toggle_play(event.client))

    def opened(self, frames: int) -> None:
        """A recording of this many frames was opened: its marks, the first frame, review on at the first scrub."""
        self.stop_playback()
        tasks, closed = timeline.event_marks(self.controller.events, frames)
        self.marks = timeline.Marks(frames, tasks, closed)
        self._review_pending = self.controller.scene_problem is None
        if self.controller.scene_problem is not None:
            self.in_3d.value = False
        self.frame.max = max(frames - 1, 1)
        self.frame.value = 0
        self.frame.disabled = self.play_button.disabled = False

    @property
    def index(self) -> int:
        return int(self.frame.value)

    # ---------------------------------------------------------------- frames
    def _frame_moved(self, event: viser.GuiEvent) -> None:
        if self._is_quiet():
            return
        if event.client is not None:  # the user scrubbed: a review
            self.begin_review()
        self.show_frame(event.client)

    def show_frame(self, client) -> None:
        """The frame on show in the camera images, the timeline and (reviewing) the 3D view."""
        if not self.controller.recording_open:
            return
        index = self.index
        try:
            frame = self.controller.frame(index)
        except Hulc2Error as exc:
            notify_error(client, exc)
            return
        static, gripper = frame["rgb_static"], frame["rgb_gripper"]
        label = self.labels.get(index)
        if label is not None:  # the affordance label of this frame: where the gripper will close
            static = mark(static, label.static_uv)
            gripper = mark(gripper, label.gripper_uv)
        self.static_image.image = static
        self.gripper_image.image = gripper
        self.draw_timeline()
        if self.in_3d.value:
            self._show_recorded(frame)

    def _show_recorded(self, frame: dict) -> None:
        """The frame's recorded scene in the 3D view, restored in the viewer copy (never the live sim's data)."""
        with self._review_lock:
            if not self.in_3d.value:  # turned off meanwhile
                return
            try:
                data = self._viewer.restore(frame["state"])
            except Hulc2Error:
                return  # said once when the recording was opened
            self.view.show_recorded(data, recorded_lights(frame["scene_obs"]))

    def begin_review(self) -> None:
        if self._review_pending:
            self._review_pending = False
            self.in_3d.value = True

    def show_live(self) -> None:
        """The live scene in the 3D view again (the review toggle off)."""
        self.in_3d.value = False

    def _review_changed(self, client) -> None:
        if self.in_3d.value and self.controller.scene_problem is not None:
            notify_error(client, UserError(self.controller.scene_problem))
            self.in_3d.value = False
            return
        if self.in_3d.value and self.controller.recording_open:
            try:
                self._show_recorded(self.controller.frame(self.index, images=False))
            except Hulc2Error as exc:
                notify_error(client, exc)
        elif not self.in_3d.value:
            with self._review_lock:
                self.view.show_live()

    def draw_timeline(self) -> None:
        """Both strips with the current window and frame (a small array each: cheap at the playback rate)."""
        window = self._window() if self.controller.recording_open else None
        marks = dataclasses.replace(self.marks, window=window, cursor=self.index)
        self.timeline.image = timeline.draw(marks)
        zoomed = window is not None and timeline.needs_zoom(window, marks.frames)
        if zoomed:
            lo, hi = timeline.zoom_range(window, marks.frames)
            self.zoom.image = timeline.draw(marks, lo, hi)
            self.zoom.label = f"window, frames {lo}-{hi - 1}"
        self.zoom.visible = zoomed

    def step_frame(self, step: int) -> None:
        self.begin_review()
        self.frame.value = int(np.clip(self.frame.value + step, 0, self.frame.max))

    # ---------------------------------------------------------------- playback
    @property
    def playing(self) -> bool:
        return self._playback is not None and self._playback.playing

    def toggle_play(self, client) -> None:
        """Play the open recording from the frame on show at its rate, or pause it."""
        if self.playing:
            self.stop_playback()
            return
        if not self.controller.recording_open:
            notify_error(client, UserError("open a recording first"))
            return
        if self.index >= self.frame.max:  # at the end: from the start again
            self.frame.value = 0
        self.begin_review()
        self.play_button.label = "Pause"
        self._playback = Playback(self._advance, self.controller.opened.control_hz, on_end=self._playback_ended).start()

    def _advance(self, frames: int) -> bool:
        """Some frames on; False at the last frame (playback stops there)."""
        if self.index >= self.frame.max:
            return False
        self.frame.value = min(self.index + frames, int(self.frame.max))
        return True

    def _playback_ended(self) -> None:
        self.play_button.label = "Play"

    def stop_playback(self) -> None:
        if self._playback is not None:
            self._playback.stop()
