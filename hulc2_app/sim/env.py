"""PlayTableEnv: the MuJoCo play table stepped at 15 Hz with relative or absolute TCP actions.

The environment owns one MjModel/MjData and must be used from one thread. Its whole state, the
light states and the controller's target included, is one MuJoCo state vector (mj_getState, see
STATE_SPEC), so any frame can be restored and re-rendered exactly.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Literal

import mujoco
import numpy as np

from hulc2_app.config import SimConfig
from hulc2_app.errors import Hulc2Error
from hulc2_app.sim import layout
from hulc2_app.sim.cameras import CameraCalibration, CameraRenderer, calibration
from hulc2_app.sim.controller import HOME_ARM_Q, IKController
from hulc2_app.sim.observation import Observation
from hulc2_app.sim.rotations import (
    euler_to_mat,
    mat_to_euler,
    mat_to_quat,
    mat_to_rotvec,
    quat_to_mat,
    rotvec_to_mat,
    top_down,
)
from hulc2_app.sim.scene import ROBOT_PREFIX, load_scene_model, scene_hash

ActionKind = Literal["rel", "abs"]
# Everything that evolves in this scene (applied forces, mocap and equality flags never change), so
# restoring it continues the simulation exactly; 122 numbers instead of mjSTATE_INTEGRATION's 293.
_S = mujoco.mjtState
STATE_SPEC = (
    _S.mjSTATE_TIME | _S.mjSTATE_QPOS | _S.mjSTATE_QVEL | _S.mjSTATE_ACT | _S.mjSTATE_WARMSTART
    | _S.mjSTATE_CTRL | _S.mjSTATE_USERDATA
)

# userdata layout (scenes/playtable.xml reserves 14 slots).
_LIGHTS = slice(0, 3)
_LATCHES = slice(3, 6)
_TARGET_POS = slice(6, 9)
_TARGET_QUAT = slice(9, 13)
_GRIPPER = 13

# scene_obs layout (26): drawer, slider, 3 buttons, 3 lights, then per block pos 3 + euler 3.
SCENE_OBS_NAMES = (
    ["drawer", "slider"]
    + [f"button_{c}" for c in layout.LIGHTS]
    + [f"light_{c}" for c in layout.LIGHTS]
    + [f"{b}_{k}" for b in layout.BLOCKS for k in ("x", "y", "z", "roll", "pitch", "yaw")]
)
# robot_obs layout (15, CALVIN): TCP pos 3, TCP euler 3, gripper width, 7 joints, gripper action.
ROBOT_OBS_NAMES = (
    ["tcp_x", "tcp_y", "tcp_z", "tcp_roll", "tcp_pitch", "tcp_yaw", "gripper_width"]
    + [f"joint{i}" for i in range(1, 8)]
    + ["gripper_action"]
)


class ActionError(Hulc2Error, ValueError):
    """An action the environment cannot execute (wrong shape or non-finite values)."""


@dataclass
class StepInfo:
    """What happened in one step besides the observation."""

    target_clipped: bool = False  # the TCP target left the workspace box and was clipped
    action_clipped: bool = False  # a rel action component was outside [-1, 1]
    toggled: tuple[str, ...] = ()  # lights whose state changed
    # The step as both action kinds (what a recording stores): rel as applied, abs as the target.
    rel: np.ndarray = field(default_factory=lambda: np.zeros(7))
    abs: np.ndarray = field(default_factory=lambda: np.zeros(7))


def validate_action(action: np.ndarray, kind: str) -> np.ndarray:
    """A float 7-vector, or ActionError saying what is wrong with it."""
    if kind not in ("rel", "abs"):
        raise ActionError(f"action kind must be 'rel' or 'abs', got {kind!r}")
    arr = np.asarray(action, dtype=float)
    if arr.shape != (7,):
        raise ActionError(f"a {kind} action has 7 components (x y z, roll pitch yaw, gripper); got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        bad = [i for i in range(7) if not np.isfinite(arr[i])]
        raise ActionError(f"action components {bad} are NaN or infinite; nothing was executed")
    return arr


class PlayTableEnv:
    """The play table. reset() then step(action) at 15 Hz; observations as in the README (The play table)."""

    def __init__(self, config: SimConfig = SimConfig()) -> None:
        self.config = config
        self.model = load_scene_model()
        self.data = mujoco.MjData(self.model)
        self.controller = IKController(config.ik)
        self.scene_hash = scene_hash()
        m = self.model
        self.dt = 1.0 / config.control_hz
        self.n_substeps = int(round(self.dt / m.opt.timestep))
        self._arm_qadr = np.array([m.jnt_qposadr[m.joint(f"{ROBOT_PREFIX}joint{i}").id] for i in range(1, 8)])
        self._finger_qadr = np.array([m.jnt_qposadr[m.joint(f"{ROBOT_PREFIX}finger_{s}").id] for s in ("left", "right")])
        self._arm_act = np.array([m.actuator(f"{ROBOT_PREFIX}joint{i}").id for i in range(1, 8)])
        self._grip_act = m.actuator(f"{ROBOT_PREFIX}gripper").id
        self._tcp = m.site(f"{ROBOT_PREFIX}tcp").id
        self._drawer_qadr = m.jnt_qposadr[m.joint("drawer").id]
        self._slider_qadr = m.jnt_qposadr[m.joint("slider").id]
        self._button_qadr = np.array([m.jnt_qposadr[m.joint(f"button_{c}").id] for c in layout.LIGHTS])
        self._block_qadr = {b: m.jnt_qposadr[m.joint(f"block_{b}").id] for b in layout.BLOCKS}
        self._block_dadr = {b: m.jnt_dofadr[m.joint(f"block_{b}").id] for b in layout.BLOCKS}
        self._lamp_geoms = np.array([m.geom(f"lamp_{c}").id for c in layout.LIGHTS])
        self._lamp_mats = np.array(
            [[m.material(f"lamp_{c}_off").id, m.material(f"lamp_{c}_on").id] for c in layout.LIGHTS]
        )
        self._renderer = (
            CameraRenderer(m, (config.static_camera, config.gripper_camera)) if config.render else None
        )
        self._workspace = config.workspace
        self._images = True  # observe() renders (when it has a renderer); without_images() turns it off
        self.render_ms = 0.0  # time the last observation's camera images took
        self.reset(seed=0)

    # ----------------------------------------------------------------- state
    def get_state(self) -> np.ndarray:
        """The full state vector (MuJoCo integration state, userdata included)."""
        state = np.empty(mujoco.mj_stateSize(self.model, STATE_SPEC))
        mujoco.mj_getState(self.model, self.data, state, STATE_SPEC)
        return state

    def set_state(self, state: np.ndarray) -> None:
        """Restore a state from get_state(); rendering it afterwards gives identical images."""
        state = np.asarray(state, dtype=float)
        expected = mujoco.mj_stateSize(self.model, STATE_SPEC)
        if state.shape != (expected,):
            raise ValueError(
                f"state vector has shape {state.shape}, this scene needs ({expected},): "
                "it was saved from a different scene version"
            )
        mujoco.mj_setState(self.model, self.data, state, STATE_SPEC)
        mujoco.mj_forward(self.model, self.data)
        self._apply_lamps()

    def reset(self, seed: int | None = None, state: np.ndarray | None = None,
              scene: layout.SceneLayout | None = None) -> Observation:
        """Start from a saved state, a given layout, or a random layout drawn from seed."""
        if state is not None:
            self.set_state(state)
            return self.observe()
        if scene is None:
            scene = layout.sample_layout(np.random.default_rng(seed))
        self.apply_layout(scene)
        return self.observe()

    def apply_layout(self, scene: layout.SceneLayout, arm_q: np.ndarray | None = None) -> None:
        """Put the scene in the given layout, the robot at home (or arm_q), and let it settle."""
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        d.qpos[self._drawer_qadr] = scene.drawer
        d.qpos[self._slider_qadr] = scene.slider
        d.userdata[_LIGHTS] = [float(scene.lights[c]) for c in layout.LIGHTS]
        for block, (x, y, z, yaw) in scene.blocks.items():
            adr = self._block_qadr[block]
            d.qpos[adr:adr + 3] = (x, y, z)
            d.qpos[adr + 3:adr + 7] = (np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2))
        arm_q = HOME_ARM_Q if arm_q is None else np.asarray(arm_q)
        finger = self.config.gripper_open_width
        if scene.held is not None:
            arm_q = self._place_held(scene.held, scene.held_pose)
            finger = layout.BLOCK_HALF[scene.held][1]
        d.qpos[self._arm_qadr] = arm_q
        d.qpos[self._finger_qadr] = finger
        d.ctrl[self._arm_act] = arm_q
        grip_open = scene.held is None
        d.ctrl[self._grip_act] = self.config.gripper_open_width if grip_open else 0.0
        mujoco.mj_forward(m, d)
        d.userdata[_TARGET_POS] = d.site_xpos[self._tcp]
        d.userdata[_TARGET_QUAT] = mat_to_quat(d.site_xmat[self._tcp].reshape(3, 3))
        d.userdata[_GRIPPER] = 1.0 if grip_open else -1.0
        self._apply_lamps()
        hold = np.zeros(7)
        hold[6] = 1.0 if grip_open else -1.0
        for _ in range(6):  # let blocks and fingers settle before the first observation
            self._advance(hold, "rel")
        d.time = 0.0

    def _place_held(self, block: str, pose: tuple[float, float, float, float]) -> np.ndarray:
        """Arm joints with the TCP at pose, and the block put between the fingers there."""
        x, y, z, yaw = pose
        arm_q = self.controller.solve(np.array([x, y, z]), mat_to_quat(top_down(yaw)))
        tcp, rot = self.controller.tcp_pose(arm_q)
        adr = self._block_qadr[block]
        # The fingers close across the block's y side: block axes follow the hand's.
        self.data.qpos[adr:adr + 3] = tcp
        self.data.qpos[adr + 3:adr + 7] = mat_to_quat(rot @ np.diag([1.0, -1.0, -1.0]))
        return arm_q

    def pose_arm(self, arm_q: np.ndarray, carry: str | None = None) -> None:
        """Put the arm at these joints at once, without stepping: the fingers and the scene stay as they are, and a
        block the hand holds (carry) moves with the hand. For showing a recorded scene with the hand elsewhere
        (affordance/arm_away.py); stepping from here is not physics the controller planned."""
        m, d = self.model, self.data
        if carry is not None:
            adr = self._block_qadr[carry]
            tcp, rot = self.tcp_pose()
            offset = rot.T @ (d.qpos[adr:adr + 3] - tcp)
            relative = rot.T @ quat_to_mat(d.qpos[adr + 3:adr + 7])
        d.qpos[self._arm_qadr] = arm_q
        mujoco.mj_forward(m, d)
        if carry is not None:
            tcp, rot = self.tcp_pose()
            d.qpos[adr:adr + 3] = tcp + rot @ offset
            d.qpos[adr + 3:adr + 7] = mat_to_quat(rot @ relative)
            mujoco.mj_forward(m, d)

    # ----------------------------------------------------------------- stepping
    def step(self, action: np.ndarray, kind: ActionKind = "rel") -> tuple[dict, StepInfo]:
        """Apply one action for 1/15 s and return (observation, info).

        rel: [dx dy dz] x 0.04 m, [droll dpitch dyaw] x 0.1 rad (world axes), gripper; components in
        [-1, 1], added to the controller's target. abs: TCP position, euler (extrinsic XYZ), gripper.
        Gripper > 0 opens, <= 0 closes.
        """
        action = validate_action(action, kind)
        info = self._advance(action, kind)
        return self.observe(), info

    def _advance(self, action: np.ndarray, kind: str) -> StepInfo:
        m, d, cfg = self.model, self.data, self.config
        info = StepInfo()
        old_pos, old_rot = self.target_pose()
        pos, rot = old_pos, old_rot
        if kind == "rel":
            clipped = np.clip(action, -1.0, 1.0)
            info.action_clipped = bool(np.any(clipped != action))
            pos = pos + clipped[:3] * cfg.rel_position_scale
            rot = rotvec_to_mat(clipped[3:6] * cfg.rel_rotation_scale) @ rot
        else:
            pos = action[:3].copy()
            rot = euler_to_mat(action[3:6])
        low, high = self._workspace
        bounded = np.clip(pos, low, high)
        info.target_clipped = bool(np.any(bounded != pos))
        quat = mat_to_quat(rot)
        gripper = 1.0 if action[6] > 0 else -1.0
        info.rel = np.concatenate([
            (bounded - old_pos) / cfg.rel_position_scale,
            mat_to_rotvec(rot @ old_rot.T) / cfg.rel_rotation_scale,
            [gripper],
        ])
        info.abs = np.concatenate([bounded, mat_to_euler(rot), [gripper]])
        d.userdata[_TARGET_POS] = bounded
        d.userdata[_TARGET_QUAT] = quat
        d.userdata[_GRIPPER] = gripper
        # IK integrates from the previous command, not the measured joints: feeding measurements
        # back makes the nearly aligned joints 1 and 3 wind up near q2 = 0 (a singularity), and a
        # blocked arm would otherwise drag its own target along.
        arm_q = d.ctrl[self._arm_act]
        finger = float(d.qpos[self._finger_qadr[0]])
        d.ctrl[self._arm_act] = self.controller.step(arm_q, finger, bounded, quat, self.dt)
        d.ctrl[self._grip_act] = cfg.gripper_open_width if d.userdata[_GRIPPER] > 0 else 0.0
        mujoco.mj_step(m, d, nstep=self.n_substeps)
        # mj_step leaves positions-derived quantities one substep stale; observations (and a
        # restored state) must describe exactly the state vector.
        mujoco.mj_forward(m, d)
        info.toggled = self._update_buttons()
        return info

    def _update_buttons(self) -> tuple[str, ...]:
        """A press past mid-travel toggles the light once; releasing re-arms the button."""
        d = self.data
        q = d.qpos[self._button_qadr]
        latched = d.userdata[_LATCHES]
        pressed = q < -layout.BUTTON_TRAVEL / 2
        released = q > -layout.BUTTON_TRAVEL / 4
        toggles = pressed & (latched < 0.5)
        if not toggles.any() and not (released & (latched > 0.5)).any():
            return ()
        lights = d.userdata[_LIGHTS]
        lights[toggles] = 1.0 - lights[toggles]
        latched[pressed] = 1.0
        latched[released] = 0.0
        d.userdata[_LIGHTS] = lights
        d.userdata[_LATCHES] = latched
        self._apply_lamps()
        return tuple(c for c, t in zip(layout.LIGHTS, toggles, strict=True) if t)

    def _apply_lamps(self) -> None:
        on = self.data.userdata[_LIGHTS] > 0.5
        self.model.geom_matid[self._lamp_geoms] = self._lamp_mats[np.arange(3), on.astype(int)]

    # ----------------------------------------------------------------- observations
    @contextmanager
    def without_images(self) -> Iterator[None]:
        """Observations without camera images while inside: steps nobody looks at (a scripted approach) skip
        the offscreen rendering, most of a step's time on a CPU."""
        before, self._images = self._images, False
        try:
            yield
        finally:
            self._images = before

    def observe(self) -> Observation:
        """Observation dict: camera images (if rendering), robot_obs, scene_obs and the state."""
        obs = Observation(robot_obs=self.robot_obs(), scene_obs=self.scene_obs(), state=self.get_state())
        if self._renderer is not None and self._images:
            started = time.perf_counter()
            (rgb_s, depth_s), (rgb_g, depth_g) = self._renderer.render(self.data)
            self.render_ms = (time.perf_counter() - started) * 1e3
            obs.update(rgb_static=rgb_s, depth_static=depth_s, rgb_gripper=rgb_g, depth_gripper=depth_g)
        return obs

    def robot_obs(self) -> np.ndarray:
        d = self.data
        pos, rot = self.tcp_pose()
        width = float(d.qpos[self._finger_qadr].sum())
        return np.concatenate([pos, mat_to_euler(rot), [width], d.qpos[self._arm_qadr], [d.userdata[_GRIPPER]]])

    def scene_obs(self) -> np.ndarray:
        d = self.data
        parts = [
            [d.qpos[self._drawer_qadr], d.qpos[self._slider_qadr]],
            d.qpos[self._button_qadr],
            d.userdata[_LIGHTS],
        ]
        for block in layout.BLOCKS:
            adr = self._block_qadr[block]
            parts += [d.qpos[adr:adr + 3], mat_to_euler(quat_to_mat(d.qpos[adr + 3:adr + 7]))]
        return np.concatenate(parts)

    def tcp_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Measured TCP position and rotation matrix."""
        return self.data.site_xpos[self._tcp].copy(), self.data.site_xmat[self._tcp].reshape(3, 3).copy()

    def target_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """The controller's current TCP target (position, rotation matrix)."""
        return self.data.userdata[_TARGET_POS].copy(), quat_to_mat(self.data.userdata[_TARGET_QUAT])

    @property
    def gripper_command(self) -> float:
        return float(self.data.userdata[_GRIPPER])

    def lights(self) -> dict[str, bool]:
        return {c: bool(v > 0.5) for c, v in zip(layout.LIGHTS, self.data.userdata[_LIGHTS], strict=True)}

    def drawer(self) -> float:
        return float(self.data.qpos[self._drawer_qadr])

    def slider(self) -> float:
        return float(self.data.qpos[self._slider_qadr])

    def block_pose(self, block: str) -> tuple[np.ndarray, np.ndarray]:
        """Block centre position and rotation matrix."""
        adr = self._block_qadr[block]
        return self.data.qpos[adr:adr + 3].copy(), quat_to_mat(self.data.qpos[adr + 3:adr + 7])

    def block_speed(self, block: str) -> float:
        adr = self._block_dadr[block]
        return float(np.linalg.norm(self.data.qvel[adr:adr + 3]))

    def camera_calibrations(self) -> dict[str, CameraCalibration]:
        """Calibrations of the 'static' and 'gripper' cameras now (the gripper camera moves)."""
        return {
            "static": calibration(self.model, self.data, self.config.static_camera),
            "gripper": calibration(self.model, self.data, self.config.gripper_camera),
        }

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
