"""Teleop tab: the TCP gizmo, gripper, record start/stop, reset, camera previews and the status line."""

from __future__ import annotations

import viser

from hulc2_app.errors import Hulc2Error
from hulc2_app.ui.errors import UserError, notify_error
from hulc2_app.ui.images import ORANGE, RED, dot
from hulc2_app.ui.scene_view import as_tuple
from hulc2_app.ui.teleop import TeleopController
from hulc2_app.wording import plural

PREVIEW_EVERY = 3  # steps: 5 Hz previews at 15 Hz


def status_line(s: dict) -> str:
    """The status line from the teleop controller's status: the sim's rate, the recording, a slow machine."""
    line = f"**sim** {s['sim_hz']:.1f} Hz · step {s['step_ms']:.1f} ms · render {s['render_ms']:.1f} ms"
    if s["recording"]:
        line += (f" · {dot(RED)} **REC** {plural(s['frames'], 'frame')} · {s['seconds']:.1f} s · "
                 f"{s['megabytes']:.2f} MB")
    else:
        line += " · not recording"
    if s["slow"]:
        line += f"\n\n{dot(ORANGE)} **{s['slow']}**"
    return line


class TeleopTab:
    def __init__(self, server: viser.ViserServer, controller: TeleopController) -> None:
        self.server = server
        self.controller = controller
        pos, wxyz = controller.goal_pose()
        self.gizmo = server.scene.add_transform_controls("/tcp_target", scale=0.18, position=as_tuple(pos),
                                                         wxyz=as_tuple(wxyz), depth_test=False)
        self.gizmo.on_update(self._on_gizmo)
        self.on_recording_saved = None  # set by the app: show the new file in the Recordings tab
        self._failure_shown: str | None = None

        self.lock = server.gui.add_checkbox("Lock gripper top-down", initial_value=controller.lock_top_down)
        self.lock.on_update(lambda _: setattr(controller, "lock_top_down", self.lock.value))
        self.gripper_button = server.gui.add_button("Close gripper", hint="hotkey G")
        self.gripper_button.on_click(lambda event: self._toggle_gripper())
        self.record_button = server.gui.add_button("Start recording", color="red", hint="hotkey R")
        self.record_button.on_click(lambda event: self._toggle_record(event.client))
        self.seed = server.gui.add_number("Seed", initial_value=0, step=1)
        reset = server.gui.add_button("Reset scene")
        reset.on_click(lambda event: self._reset(event.client))
        self.status = server.gui.add_markdown("starting...")
        self.static_image = server.gui.add_image(controller.loop.obs["rgb_static"], label="static camera")
        self.gripper_image = server.gui.add_image(controller.loop.obs["rgb_gripper"], label="gripper camera")

        server.gui.add_command("Toggle gripper", hotkey="G").on_trigger(lambda event: self._toggle_gripper())
        server.gui.add_command("Start/stop recording", hotkey="R").on_trigger(
            lambda event: self._toggle_record(event.client))
        controller.loop.add_listener(self._on_step)

    # callbacks run in viser's thread pool: they only call the controller
    def _on_gizmo(self, event) -> None:
        try:
            self.controller.set_target(self.gizmo.position, self.gizmo.wxyz)
        except Hulc2Error as exc:
            notify_error(event.client, exc)

    def _toggle_gripper(self) -> None:
        is_open = self.controller.toggle_gripper()
        self.gripper_button.label = "Close gripper" if is_open else "Open gripper"

    def _toggle_record(self, client) -> None:
        try:
            if self.controller.recording:
                path = self.controller.stop_recording()
                if self.on_recording_saved is not None:
                    self.on_recording_saved(path)
                if client is not None:
                    client.add_notification("Recording saved", path.name, color="green", auto_close_seconds=5.0)
            else:
                self.controller.start_recording()
        except Hulc2Error as exc:
            notify_error(client, exc)
        finally:  # the button says what the controller is doing, also after a failure
            self._show_recording_state()

    def _show_recording_state(self) -> None:
        self.record_button.label = "Stop recording" if self.controller.recording else "Start recording"

    def _reset(self, client) -> None:
        try:
            self.controller.reset(int(self.seed.value))
        except Hulc2Error as exc:
            notify_error(client, exc)
            return
        pos, wxyz = self.controller.goal_pose()
        self.gizmo.position, self.gizmo.wxyz = as_tuple(pos), as_tuple(wxyz)

    # sim thread
    def _on_step(self, env, obs, info) -> None:
        steps = self.controller.loop.steps
        if steps % PREVIEW_EVERY == 0:
            self.static_image.image = obs["rgb_static"]
            self.gripper_image.image = obs["rgb_gripper"]
        if steps % 8 == 0:
            failure = self.controller.recording_failure
            if failure is not None and failure != self._failure_shown:  # a recording stopped by itself
                self._failure_shown = failure
                self._show_recording_state()
                for client in self.server.get_clients().values():
                    notify_error(client, UserError(failure))
            self.status.content = status_line(self.controller.status())
