"""Rotation conventions: CALVIN's euler angles (extrinsic XYZ, i.e. R = Rz(yaw) Ry(pitch) Rx(roll))."""

from __future__ import annotations

import mujoco
import numpy as np


def euler_to_mat(euler: np.ndarray) -> np.ndarray:
    """Rotation matrix from (roll, pitch, yaw), extrinsic XYZ."""
    quat = np.empty(4)
    mujoco.mju_euler2Quat(quat, np.asarray(euler, dtype=float), "XYZ")
    return quat_to_mat(quat)


def mat_to_euler(mat: np.ndarray) -> np.ndarray:
    """(roll, pitch, yaw) of a rotation matrix, extrinsic XYZ; pitch in [-pi/2, pi/2]."""
    pitch = np.arcsin(np.clip(-mat[2, 0], -1.0, 1.0))
    if abs(mat[2, 0]) < 1.0 - 1e-9:
        roll = np.arctan2(mat[2, 1], mat[2, 2])
        yaw = np.arctan2(mat[1, 0], mat[0, 0])
    else:  # gimbal lock: put everything in yaw
        roll = 0.0
        yaw = np.arctan2(-mat[0, 1], mat[1, 1])
    return np.array([roll, pitch, yaw])


def quat_to_mat(quat: np.ndarray) -> np.ndarray:
    mat = np.empty(9)
    mujoco.mju_quat2Mat(mat, np.asarray(quat, dtype=float))
    return mat.reshape(3, 3)


def mat_to_quat(mat: np.ndarray) -> np.ndarray:
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, np.asarray(mat, dtype=float).reshape(9))
    return quat


def rotvec_to_mat(rotvec: np.ndarray) -> np.ndarray:
    """Rotation about axis rotvec/|rotvec| by |rotvec| radians."""
    angle = float(np.linalg.norm(rotvec))
    if angle < 1e-12:
        return np.eye(3)
    quat = np.empty(4)
    mujoco.mju_axisAngle2Quat(quat, np.asarray(rotvec, dtype=float) / angle, angle)
    return quat_to_mat(quat)


def mat_to_rotvec(mat: np.ndarray) -> np.ndarray:
    """Axis-angle vector of a rotation matrix (angle in [0, pi])."""
    vel = np.empty(3)
    mujoco.mju_quat2Vel(vel, mat_to_quat(mat), 1.0)
    return vel


def yaw_of(mat: np.ndarray) -> float:
    """Heading of a frame's x axis in the world xy plane."""
    return float(np.arctan2(mat[1, 0], mat[0, 0]))


def wrap_angle(angle: float) -> float:
    """Angle wrapped to (-pi, pi]."""
    return float((angle + np.pi) % (2 * np.pi) - np.pi)


def top_down(yaw: float) -> np.ndarray:
    """TCP orientation pointing straight down with its opening axis (y) at the given heading.

    yaw = 0 is the home orientation: z down, x along world x, fingers opening along world y.
    """
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, s, 0.0], [s, -c, 0.0], [0.0, 0.0, -1.0]])
