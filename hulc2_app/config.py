"""Typed configuration of the simulation, controller, oracle, play and the data commands (the models' and the
agent's settings live in their own packages: affordance/config.py, policy/config.py, agent/hulc2.py)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class Folders:
    """Where the app keeps its files: the defaults of every command and of the app."""

    recordings: str = "recordings"  # MCAP files, and inside it the three below
    models: str = "models"  # training runs, one folder each
    database: str = "annotations.sqlite3"  # language annotations (in the recordings folder)
    cache: str = ".cache"  # training caches and feature arrays (in the recordings folder)
    labels: str = "affordance_labels.npz"  # extracted affordance labels (in the recordings folder)

    def database_path(self, recordings: str | Path) -> Path:
        return Path(recordings) / self.database

    def cache_root(self, recordings: str | Path) -> Path:
        return Path(recordings) / self.cache

    def labels_path(self, recordings: str | Path) -> Path:
        return Path(recordings) / self.labels


FOLDERS = Folders()


@dataclass(frozen=True)
class DataConfig:
    """Defaults of the data commands: scripted collection, annotation, labels and the training cache."""

    collect_minutes: float = 10.0  # simulated minutes in total
    collect_workers: int = 2
    annotate_fraction: float = 0.01  # language-annotated windows per frame: CALVIN's "1%"
    label_horizon: int = 30  # frames labelled before an interaction: 2 s at 15 Hz, the reference's 60 at 30 Hz
    cache_static_size: int = 128  # px, the affordance model's input
    cache_gripper_size: int = 84  # px, the gripper camera's own size


DATA = DataConfig()


@dataclass(frozen=True)
class CameraConfig:
    """An offscreen camera: which MJCF camera, and the image size rendered from it."""

    name: str
    width: int
    height: int


@dataclass(frozen=True)
class IKConfig:
    """mink differential IK: task weights and joint speed limits (Franka datasheet, rad/s)."""

    position_cost: float = 1.0
    orientation_cost: float = 0.5
    posture_cost: float = 1e-3
    lm_damping: float = 1e-4
    solver: str = "daqp"
    max_joint_velocity: tuple[float, ...] = (2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61)


@dataclass(frozen=True)
class SimConfig:
    """The play table environment (CALVIN conventions, rescaled to 15 Hz control)."""

    control_hz: float = 15.0
    static_camera: CameraConfig = CameraConfig("static", 200, 200)
    gripper_camera: CameraConfig = CameraConfig("panda/gripper", 84, 84)
    render: bool = True
    # Relative actions: metres and radians per step for an action component of 1.
    rel_position_scale: float = 0.04
    rel_rotation_scale: float = 0.1
    # The TCP target is clipped to this box (metres, world frame).
    workspace_low: tuple[float, float, float] = (0.15, -0.45, 0.005)
    workspace_high: tuple[float, float, float] = (0.80, 0.45, 0.55)
    gripper_open_width: float = 0.04  # per finger, metres
    ik: IKConfig = field(default_factory=IKConfig)

    @property
    def workspace(self) -> tuple[np.ndarray, np.ndarray]:
        return np.array(self.workspace_low), np.array(self.workspace_high)


@dataclass(frozen=True)
class OracleConfig:
    """Success thresholds of the oracle, after CALVIN's (start-of-subtask state vs now)."""

    drawer_delta: float = 0.12  # m of drawer travel for open/close
    slider_delta: float = 0.15  # m of door travel for left/right
    drawer_open_above: float = 0.11  # symbolic: drawer counts as open beyond this
    slider_left_above: float = 0.14  # symbolic: door counts as left beyond this
    lift_height: float = 0.05  # m a lifted block must rise
    lift_height_slider: float = 0.03
    rotate_yaw_deg: float = 60.0
    rotate_tilt_deg: float = 30.0
    rotate_max_displacement: float = 0.1
    push_displacement: float = 0.1  # m along y (left/right as the robot sees it)
    resting_speed: float = 0.05  # m/s below which a block counts as resting
    lost_below_z: float = -0.05  # a block lower than this fell off the table


@dataclass(frozen=True)
class PlayConfig:
    """Scripted play: how tasks are chained, and how much noise and idling goes in."""

    waypoint_noise: float = 0.004  # m, std of the offset added to each waypoint
    idle_probability: float = 0.3  # chance of an idle wander between two tasks
    rest_probability: float = 0.2  # chance of a rest between two tasks (hand empty): home or near it
    home_share: float = 0.7  # of the rests, those at the home pose itself (the rest within neutral_spread)
    neutral_spread: float = 0.08  # m, largest offset of a neutral rest pose from home, per axis
    rest_steps: tuple[int, int] = (8, 30)  # pause at a rest pose, steps (a range, upper bound excluded)
    # The next task is drawn by need (tasks/play.py choose_move): how many moves ahead a move's use is
    # looked for, what a later task's need is worth now, and how strongly the neediest are preferred
    # (the need raised to this power).
    lookahead: int = 2
    lookahead_discount: float = 0.5
    balance_sharpness: float = 3.0
    max_task_steps: int = 240  # a skill that has not finished by then is abandoned


ORACLE = OracleConfig()
