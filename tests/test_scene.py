import warnings

import mujoco
import numpy as np

from hulc2_app.sim import scene
from hulc2_app.sim.controller import ARM_JOINTS

# Franka Emika's published joint limits (rad).
FRANKA_LIMITS = np.array([
    [-2.8973, 2.8973], [-1.7628, 1.7628], [-2.8973, 2.8973], [-3.0718, -0.0698],
    [-2.8973, 2.8973], [-0.0175, 3.7525], [-2.8973, 2.8973],
])


def test_scene_loads_without_warnings_and_steps_cleanly():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        model = scene.load_scene_model()
    data = mujoco.MjData(model)
    mujoco.mj_step(model, data, nstep=200)
    assert all(w.number == 0 for w in data.warning)
    for name in ("table", "drawer", "drawer_top", "slider", "container"):
        assert model.geom(name).id >= 0


def test_robot_has_standard_franka_joint_limits():
    model = scene.load_robot_model()
    limits = np.array([model.jnt_range[model.joint(j).id] for j in ARM_JOINTS])
    np.testing.assert_allclose(limits, FRANKA_LIMITS, atol=1e-4)


def test_meshes_come_from_the_installed_package_in_two_sets():
    model = scene.load_scene_model()
    full = [g for g in range(model.ngeom) if model.geom_group[g] == scene.GROUP_FULL_MESH]
    low = [g for g in range(model.ngeom) if model.geom_group[g] == scene.GROUP_LOW_POLY]
    assert len(full) == len(low) == 11
    faces = lambda geoms: sum(model.mesh_facenum[model.geom_dataid[g]] for g in geoms)  # noqa: E731
    assert faces(low) * 20 < faces(full), "the camera set must be far lighter than the browser set"
    assert not list(scene.SCENES_DIR.glob("**/*.stl")), "meshes must not be copied into the repository"


def test_scene_hash_is_stable():
    first = scene.scene_hash()
    scene.scene_hash.cache_clear()
    assert scene.scene_hash() == first
    assert len(first) == 64
