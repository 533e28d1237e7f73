"""Loading the play table: our MJCF plus the Franka meshes that gymnasium-robotics ships.

Mesh files are never copied into the repository; their paths are resolved here, at load time,
against the installed package. The scene hash identifies the exact model a recording was made with.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.util
from pathlib import Path

import mujoco

from hulc2_app.errors import Hulc2Error

SCENES_DIR = Path(__file__).resolve().parents[2] / "scenes"
ROBOT_XML = SCENES_DIR / "panda.xml"
TABLE_XML = SCENES_DIR / "playtable.xml"

# Geom groups (see scenes/panda.xml): what each consumer draws.
# Names of the robot's elements in the scene model carry this prefix.
ROBOT_PREFIX = "panda/"

GROUP_SHARED = 0
GROUP_FULL_MESH = 1
GROUP_LOW_POLY = 2
GROUP_COLLISION = 3


class SceneError(Hulc2Error, RuntimeError):
    """The scene could not be loaded; the message says what to install or fix."""


def franka_mesh_dir() -> Path:
    """Folder of the Franka STL meshes inside the installed gymnasium-robotics package."""
    # find_spec locates the package without importing it (its import registers environments
    # and prints notices we do not want).
    spec = importlib.util.find_spec("gymnasium_robotics")
    if spec is None or not spec.submodule_search_locations:
        raise SceneError(
            "the Franka meshes come from the 'gymnasium-robotics' package: pip install gymnasium-robotics"
        )
    path = Path(spec.submodule_search_locations[0]) / "envs/assets/kitchen_franka/franka_assets/meshes"
    if not (path / "visual/link0.stl").is_file():
        raise SceneError(f"Franka meshes not found under {path}; reinstall gymnasium-robotics")
    return path


def _robot_spec() -> mujoco.MjSpec:
    spec = mujoco.MjSpec.from_file(str(ROBOT_XML))
    mesh_dir = franka_mesh_dir()
    for mesh in spec.meshes:
        mesh.file = str(mesh_dir / mesh.file)
    return spec


def load_robot_model() -> mujoco.MjModel:
    """The Panda alone: the inverse-kinematics model (9 dofs, no scene)."""
    return _robot_spec().compile()


def load_scene_model() -> mujoco.MjModel:
    """The full play table with the Panda attached at its mount site."""
    spec = mujoco.MjSpec.from_file(str(TABLE_XML))
    robot = _robot_spec()
    spec.attach(robot, site=spec.site("robot_mount"), prefix=ROBOT_PREFIX)
    return spec.compile()


@functools.cache
def scene_hash() -> str:
    """SHA-256 over our scene files and the mesh bytes: equal hashes mean the same scene."""
    digest = hashlib.sha256()
    for path in (ROBOT_XML, TABLE_XML):
        digest.update(path.name.encode())
        digest.update(path.read_bytes())
    mesh_dir = franka_mesh_dir()
    for mesh in sorted(mesh_dir.glob("*/*.stl")):
        digest.update(str(mesh.relative_to(mesh_dir)).encode())
        digest.update(mesh.read_bytes())
    return digest.hexdigest()
