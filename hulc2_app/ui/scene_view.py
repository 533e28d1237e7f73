"""The 3D view: mjviser's ViserMujocoScene with the full meshes, plus lamp overlays.

The browser draws the scene itself; the server only streams body poses (15 Hz) and lamp colours. It shows the live
env, or a recorded scene under review (a viewer copy of the model's data, ui/replay.py): while a review is on, the
live updates leave the view alone.
"""

from __future__ import annotations

import threading

import mujoco
import numpy as np
import viser
from mjviser import ViserMujocoScene

from hulc2_app.sim import layout
from hulc2_app.sim.env import PlayTableEnv
from hulc2_app.sim.scene import GROUP_FULL_MESH, GROUP_LOW_POLY, GROUP_SHARED

_LAMP_COLORS = {"red": (255, 60, 50), "green": (70, 255, 80), "blue": (80, 120, 255)}
_LAMP_OFF = {"red": (80, 20, 20), "green": (20, 70, 20), "blue": (20, 30, 80)}


class SceneView:
    """Streams an environment's state to every connected browser."""

    def __init__(self, server: viser.ViserServer, env: PlayTableEnv, meshes: str = "full") -> None:
        """meshes='low' draws the camera meshes instead: for browsers without a GPU (CI)."""
        self.server = server
        self.scene = ViserMujocoScene(server, env.model, num_envs=1)
        self.scene.camera_tracking_enabled = False
        # Shadows and an HDR environment cost a software-rendered browser seconds per frame.
        server.scene.configure_default_lights(enabled=True, cast_shadow=False)
        if meshes == "low":
            server.scene.configure_environment_map(hdri=None)
        groups = [False] * 6
        groups[GROUP_SHARED] = True
        groups[GROUP_FULL_MESH if meshes == "full" else GROUP_LOW_POLY] = True
        self.scene.geom_groups_visible = groups
        self.scene.rebuild_visual_handles()
        self._lamps = {}
        for color in layout.LIGHTS:
            pos = env.model.geom(f"lamp_{color}").pos
            self._lamps[color] = server.scene.add_icosphere(
                f"/lamps/{color}", radius=0.022, color=_LAMP_OFF[color], position=tuple(pos))
        self._lights: dict[str, bool] = {}
        self._lock = threading.Lock()  # the sim thread's live updates against a review's frames
        self._reviewing = False
        self.update(env)

    @property
    def reviewing(self) -> bool:
        """Whether the view shows a recorded scene instead of the live env."""
        return self._reviewing

    def update(self, env: PlayTableEnv) -> None:
        """Push the live env's poses (call from the sim thread); nothing while a recorded scene is shown."""
        with self._lock:
            if not self._reviewing:
                self._push(env.data, env.lights())

    def show_recorded(self, data: mujoco.MjData, lights: dict[str, bool]) -> None:
        """Show another MjData of the same model (a recorded state) until show_live()."""
        with self._lock:
            self._reviewing = True
            self._push(data, lights)

    def show_live(self) -> None:
        """Back to the live env, from its next step on."""
        with self._lock:
            self._reviewing = False

    def _push(self, data: mujoco.MjData, lights: dict[str, bool]) -> None:
        self.scene.update_from_mjdata(data)
        if lights != self._lights:
            for color, on in lights.items():
                self._lamps[color].color = _LAMP_COLORS[color] if on else _LAMP_OFF[color]
            self._lights = lights

    @staticmethod
    def default_camera(client: viser.ClientHandle) -> None:
        client.camera.position = (1.25, -0.55, 0.85)
        client.camera.look_at = (0.42, 0.0, 0.05)
        client.camera.up_direction = (0.0, 0.0, 1.0)


def as_tuple(values: np.ndarray) -> tuple[float, ...]:
    return tuple(float(v) for v in values)
