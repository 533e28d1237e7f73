"""Camera calibration (pinhole, OpenGL frame) and the cheap offscreen renderer for both cameras.

Offscreen rendering on a CPU (Mesa llvmpipe) dominates the cost of a step, so the renderer draws
only the shared and low-poly geom groups, with shadows, reflections and the skybox off; the model's
offsamples is 0 (no MSAA). One scene update serves both cameras.
"""

from __future__ import annotations

import contextlib
import os
from dataclasses import dataclass

import mujoco
import numpy as np

from hulc2_app.config import CameraConfig
from hulc2_app.sim.scene import GROUP_FULL_MESH, GROUP_LOW_POLY, GROUP_SHARED

# Mesa's llvmpipe rasterises in worker threads by default; for 200x200 and 84x84 images the hand-off
# costs more than it saves (measured: ~30% more steps/s rasterising in the calling thread), and it
# leaves the other core to a second worker process. Read when the GL context is created.
os.environ.setdefault("LP_NUM_THREADS", "0")


@dataclass(frozen=True)
class CameraCalibration:
    """Intrinsics and extrinsics of one camera at one instant.

    The camera frame is OpenGL's: x right, y up, looking down -z. Pixel (u, v) has u along the
    image columns and v down the rows, with the principal point at the image centre.
    """

    name: str
    width: int
    height: int
    fovy_deg: float
    cam_to_world: np.ndarray  # 4x4

    @property
    def focal(self) -> float:
        return self.height / (2.0 * np.tan(np.deg2rad(self.fovy_deg) / 2.0))

    @property
    def intrinsics(self) -> np.ndarray:
        """3x3 K in the computer-vision convention (u right, v down)."""
        f = self.focal
        return np.array([[f, 0.0, self.width / 2.0], [0.0, f, self.height / 2.0], [0.0, 0.0, 1.0]])

    @property
    def world_to_cam(self) -> np.ndarray:
        rot, pos = self.cam_to_world[:3, :3], self.cam_to_world[:3, 3]
        out = np.eye(4)
        out[:3, :3] = rot.T
        out[:3, 3] = -rot.T @ pos
        return out

    def project(self, world_xyz: np.ndarray) -> np.ndarray:
        """World points (..., 3) -> (..., 3) of (u, v, depth), depth along the viewing axis in metres."""
        pts = np.asarray(world_xyz, dtype=float)
        w2c = self.world_to_cam
        cam = pts @ w2c[:3, :3].T + w2c[:3, 3]
        depth = -cam[..., 2]
        f = self.focal
        u = self.width / 2.0 + f * cam[..., 0] / depth
        v = self.height / 2.0 - f * cam[..., 1] / depth
        return np.stack([u, v, depth], axis=-1)

    def deproject(self, u: np.ndarray | float, v: np.ndarray | float, depth: np.ndarray | float) -> np.ndarray:
        """Pixel coordinates and depth -> world points (..., 3); the inverse of project."""
        u, v, depth = (np.asarray(x, dtype=float) for x in (u, v, depth))
        f = self.focal
        cam = np.stack(
            [(u - self.width / 2.0) * depth / f, -(v - self.height / 2.0) * depth / f, -depth], axis=-1
        )
        return cam @ self.cam_to_world[:3, :3].T + self.cam_to_world[:3, 3]

    def to_dict(self) -> dict:
        """JSON-friendly form, for recordings' metadata."""
        return {
            "name": self.name,
            "width": self.width,
            "height": self.height,
            "fovy_deg": self.fovy_deg,
            "intrinsics": self.intrinsics.tolist(),
            "cam_to_world": self.cam_to_world.tolist(),
        }


def calibration(model: mujoco.MjModel, data: mujoco.MjData, camera: CameraConfig) -> CameraCalibration:
    """Calibration of an MJCF camera in the current (forward-computed) state."""
    cam_id = model.camera(camera.name).id
    pose = np.eye(4)
    pose[:3, :3] = data.cam_xmat[cam_id].reshape(3, 3)
    pose[:3, 3] = data.cam_xpos[cam_id]
    return CameraCalibration(camera.name, camera.width, camera.height, float(model.cam_fovy[cam_id]), pose)


class CameraRenderer:
    """Renders RGB and metric depth for a fixed set of MJCF cameras into one offscreen buffer.

    The cameras' viewports sit side by side in one framebuffer and are read back with a single
    mjr_readPixels (on llvmpipe every read-back waits for the rasteriser).
    """

    def __init__(self, model: mujoco.MjModel, cameras: tuple[CameraConfig, ...], cheap: bool = True) -> None:
        """cheap=False draws the full meshes with shadows and reflections (the benchmark's reference)."""
        self._model = model
        self._cameras = cameras
        width = sum(c.width for c in cameras)
        height = max(c.height for c in cameras)
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, height)
        self._gl = mujoco.GLContext(model.vis.global_.offwidth, model.vis.global_.offheight)
        with self._current():
            self._context = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150)
            mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._context)
        self._scene = mujoco.MjvScene(model, maxgeom=2000)
        for flag in (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION, mujoco.mjtRndFlag.mjRND_SKYBOX):
            self._scene.flags[flag] = 0 if cheap else 1
        self._option = mujoco.MjvOption()
        self._option.geomgroup[:] = 0
        self._option.geomgroup[GROUP_SHARED] = 1
        self._option.geomgroup[GROUP_LOW_POLY if cheap else GROUP_FULL_MESH] = 1
        self._option.sitegroup[:] = 0
        self._perturb = mujoco.MjvPerturb()
        self._mjv_cameras = []
        self._viewports = []
        left = 0
        for cam in cameras:
            mjv_cam = mujoco.MjvCamera()
            mjv_cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
            mjv_cam.fixedcamid = model.camera(cam.name).id
            self._mjv_cameras.append(mjv_cam)
            self._viewports.append(mujoco.MjrRect(left, 0, cam.width, cam.height))
            left += cam.width
        self._whole = mujoco.MjrRect(0, 0, width, height)
        extent = model.stat.extent
        self._near = model.vis.map.znear * extent
        self._far = model.vis.map.zfar * extent
        self._rgb = np.empty((height, width, 3), np.uint8)
        self._zbuf = np.empty((height, width), np.float32)

    def _current(self):
        """Make the GL context current only while rendering, so any one thread may render next
        (the app builds the environment in one thread and steps it in another)."""
        if hasattr(self._gl, "as_current"):
            return self._gl.as_current()
        self._gl.make_current()
        return contextlib.nullcontext()

    def render(self, data: mujoco.MjData) -> list[tuple[np.ndarray, np.ndarray]]:
        """(rgb uint8 HxWx3, depth float32 HxW in metres) per camera, rows top to bottom."""
        with self._current():
            self._draw(data)
        out = []
        for cam, viewport in zip(self._cameras, self._viewports, strict=True):
            cols = slice(viewport.left, viewport.left + cam.width)
            rows = slice(cam.height - 1, None, -1)  # OpenGL rows run bottom to top
            zbuf = self._zbuf[rows, cols]
            depth = self._near / (1.0 - zbuf * (1.0 - self._near / self._far))
            out.append((self._rgb[rows, cols].copy(), depth.astype(np.float32)))
        return out

    def _draw(self, data: mujoco.MjData) -> None:
        mujoco.mjv_updateScene(
            self._model, data, self._option, self._perturb, self._mjv_cameras[0],
            mujoco.mjtCatBit.mjCAT_ALL, self._scene,
        )
        for i, (mjv_cam, viewport) in enumerate(zip(self._mjv_cameras, self._viewports, strict=True)):
            if i > 0:  # the geoms are the same for every camera: only move the viewpoint
                mujoco.mjv_updateCamera(self._model, data, mjv_cam, self._scene)
            mujoco.mjr_render(viewport, self._scene, self._context)
        mujoco.mjr_readPixels(self._rgb, self._zbuf, self._whole, self._context)

    def close(self) -> None:
        with self._current():
            self._context.free()
        self._gl.free()
