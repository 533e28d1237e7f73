"""The records that pass between the environment, the recorder, the reader and the cache.

Typed so a misspelt key is a type error, not a KeyError deep inside training. The images are there
only when the environment renders (a physics-only env judges states without them).
"""

from __future__ import annotations

from typing import NotRequired, TypedDict

import numpy as np


class Observation(TypedDict):
    """What PlayTableEnv observes after a reset or a step."""

    robot_obs: np.ndarray  # (15,) CALVIN's layout: TCP pos, euler, gripper width, 7 joints, gripper action
    scene_obs: np.ndarray  # (26,) drawer, slider, 3 buttons, 3 lights, each block's pos + euler
    state: np.ndarray  # the MuJoCo integration state (mj_getState): restores the frame exactly
    rgb_static: NotRequired[np.ndarray]  # (200, 200, 3) uint8
    depth_static: NotRequired[np.ndarray]  # (200, 200) metres
    rgb_gripper: NotRequired[np.ndarray]  # (84, 84, 3) uint8
    depth_gripper: NotRequired[np.ndarray]  # (84, 84) metres


class Frame(TypedDict):
    """One recorded frame: the observation at a step and the action taken from it."""

    frame: int  # 0-based index in the recording
    robot_obs: np.ndarray
    scene_obs: np.ndarray
    state: np.ndarray
    rel: np.ndarray  # (7,) the rel action in [-1, 1]
    abs: np.ndarray  # (7,) the TCP target it led to: position, euler, gripper
    source: str  # teleop, scripted or agent
    rgb_static: NotRequired[np.ndarray]  # decoded JPEG, when images were asked for
    rgb_gripper: NotRequired[np.ndarray]
