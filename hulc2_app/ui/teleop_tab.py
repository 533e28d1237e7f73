"""Teleop tab: the TCP gizmo, keyboard nudges, gripper, record start/stop, reset, camera previews, the TCP pose
readout and the status line."""

from __future__ import annotations

import threading
from collections.abc import Callable

import numpy as np
import viser

from hulc2_app.errors import Hulc2Error
from hulc2_app.sim.rotations import yaw_of
from hulc2_app.ui.errors import UserError, notify_error
from hulc2_app.ui.images import ORANGE, RED, dot
from hulc2_app.ui.scene_view import as_tuple
from hulc2_app.ui.teleop import NUDGE_STEPS, TeleopController
from hulc2_app.wording import fixed, plural

PREVIEW_EVERY = 3  # steps: 5 Hz previews at 15 Hz
READOUT_EVERY = 5  # steps: the TCP pose readout at 3 Hz
# Keys viser's camera leaves alone (it takes W A S D Q E and the arrows): the axis letters move the goal along
# +x, +y, +z, with Shift the other way; T turns it (yaw) anticlockwise seen from above, Shift+T clockwise.
NUDGE_KEYS = {"X": 0, "Y": 1, "Z": 2, "T": 3}  # key -> axis (3: yaw)
MISSED_GIZMO_HINT = ("drag the gizmo's arrows or rings to move the hand; the mouse elsewhere moves the camera "
                     "(or nudge it with X, Y, Z and T, Shift for the other way)")


def nudge_options() -> dict[str, str]:
    """The speed dropdown's options (what each step is) -> the speed's name in NUDGE_STEPS."""
    return {f"{name}: {100 * metres:g} cm, {degrees:g}°": name for name, (metres, degrees) in NUDGE_STEPS.items()}


def nudge_label(axis: int, direction: float) -> str:
    """The command palette's name for a nudge key."""
    if axis == 3:
        return f"Turn the goal {'anticlockwise' if direction > 0 else 'clockwise'}"
    return f"Nudge the goal {'+' if direction > 0 else '-'}{'xyz'[axis]}"


def pose_readout(position: np.ndarray, rotation: np.ndarray, gripper_width: float) -> str:
    """The TCP pose for people: x, y, z in cm, the yaw in degrees (0 at home), the gripper's opening in cm."""
    x, y, z = 100 * np.asarray(position, dtype=float)
    return (f"**TCP** x {fixed(x)} · y {fixed(y)} · z {fixed(z)} cm · yaw {fixed(np.degrees(yaw_of(rotation)), 0)}° · "
            f"gripper {fixed(100 * gripper_width)} cm")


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
        # client id -> its scene click callback, until the hint has shown or the user has moved the gizmo
        self._hint_pending: dict[int, Callable[[viser.SceneClickEvent], None]] = {}
        self._hint_lock = threading.Lock()

        self.lock = server.gui.add_checkbox("Lock gripper top-down", initial_value=controller.lock_top_down)
        self.lock.on_update(lambda _: setattr(controller, "lock_top_down", self.lock.value))
        self.gripper_button = server.gui.add_button("Close gripper", hint="hotkey G")
        self.gripper_button.on_click(lambda event: self._toggle_gripper())
        self.record_button = server.gui.add_button("Start recording", color="red", hint="hotkey R")
        self.record_button.on_click(lambda event: self._toggle_record(event.client))
        self.seed = server.gui.add_number("Seed", initial_value=0, step=1)
        reset = server.gui.add_button("Reset scene")
        reset.on_click(lambda event: self._reset(event.client))
        options = nudge_options()
        self.nudge_speed = server.gui.add_dropdown("Nudge step", options=tuple(options), initial_value=next(
            label for label, name in options.items() if name == "normal"),
            hint="keys X, Y, Z move the goal along +x, +y, +z and T turns it; Shift: the other way")
        self.readout = server.gui.add_markdown(pose_readout(*controller.env.tcp_pose(),
                                                            controller.loop.obs["robot_obs"][6]))
        self.status = server.gui.add_markdown("starting...")
        self.static_image = server.gui.add_image(controller.loop.obs["rgb_static"], label="static camera")
        self.gripper_image = server.gui.add_image(controller.loop.obs["rgb_gripper"], label="gripper camera")

        server.gui.add_command("Toggle gripper", hotkey="G").on_trigger(lambda event: self._toggle_gripper())
        server.gui.add_command("Start/stop recording", hotkey="R").on_trigger(
            lambda event: self._toggle_record(event.client))
        for key, axis in NUDGE_KEYS.items():
            for modifier, direction in ((None, 1.0), ("shift", -1.0)):
                command = server.gui.add_command(nudge_label(axis, direction), hotkey=key, modifier=modifier)
                command.on_trigger(lambda event, a=axis, d=direction: self._nudge(event.client, a, d))
        server.on_client_connect(self._watch_for_missed_gizmo)
        server.on_client_disconnect(self._forget_client)
        controller.loop.add_listener(self._on_step)

    # callbacks run in viser's thread pool: they only call the controller
    def _on_gizmo(self, event) -> None:
        if event.client is not None:  # this user has found the gizmo: no hint for them
            self._hint_done(event.client, show=False)
        try:
            self.controller.set_target(self.gizmo.position, self.gizmo.wxyz)
        except Hulc2Error as exc:
            notify_error(event.client, exc)

    def _nudge(self, client, axis: int, direction: float) -> None:
        """One key press: the goal moves (or turns) by the chosen step, and the gizmo with it."""
        metres, degrees = NUDGE_STEPS[nudge_options()[self.nudge_speed.value]]
        offset = np.zeros(3)
        if axis < 3:
            offset[axis] = direction * metres
        try:
            pos, wxyz = self.controller.nudge(offset, direction * degrees if axis == 3 else 0.0)
        except Hulc2Error as exc:
            notify_error(client, exc)
            return
        self.gizmo.position, self.gizmo.wxyz = as_tuple(pos), as_tuple(wxyz)

    def _watch_for_missed_gizmo(self, client: viser.ClientHandle) -> None:
        """A click in the 3D view that the gizmo did not take (viser reports clicks on anything but the gizmo,
        and a drag there moves the camera) gets the hint once, while teleop has the arm; the watch ends then,
        or when the user first moves the gizmo."""

        def clicked(event: viser.SceneClickEvent) -> None:
            if self.controller.loop.source_name == "teleop":
                self._hint_done(client, show=True)

        with self._hint_lock:
            self._hint_pending[client.client_id] = clicked
        client.scene.on_click()(clicked)

    def _forget_client(self, client: viser.ClientHandle) -> None:
        with self._hint_lock:
            self._hint_pending.pop(client.client_id, None)

    def _hint_done(self, client: viser.ClientHandle, show: bool) -> None:
        with self._hint_lock:
            clicked = self._hint_pending.pop(client.client_id, None)
        if clicked is None:
            return
        client.scene.remove_click_callback(clicked)
        if show:
            client.add_notification("Missed the gizmo", MISSED_GIZMO_HINT, color="blue", auto_close_seconds=12.0)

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
        if steps % READOUT_EVERY == 0:
            self.readout.content = pose_readout(*env.tcp_pose(), obs["robot_obs"][6])
