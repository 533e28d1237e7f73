"""Renders the README's pictures of the play table: python docs/render_images.py"""

from __future__ import annotations

import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from PIL import Image  # noqa: E402

from hulc2_app.sim import layout  # noqa: E402
from hulc2_app.sim.env import PlayTableEnv  # noqa: E402
from hulc2_app.sim.scene import GROUP_FULL_MESH, GROUP_SHARED  # noqa: E402

OUT = Path(__file__).parent / "images"


def main() -> None:
    env = PlayTableEnv()
    scene = layout.sample_layout(np.random.default_rng(4), drawer_open=True, slider_left=False,
                                 lights={"red": True, "green": False, "blue": True},
                                 placements={"red": "table", "blue": "drawer", "pink": "slider"})
    obs = env.reset(scene=scene)
    model = env.model
    model.vis.global_.offwidth, model.vis.global_.offheight = 960, 640
    renderer = mujoco.Renderer(model, 640, 960)
    option = mujoco.MjvOption()
    option.geomgroup[:] = 0
    option.geomgroup[GROUP_SHARED] = option.geomgroup[GROUP_FULL_MESH] = 1
    camera = mujoco.MjvCamera()
    camera.lookat[:] = [0.42, 0.0, 0.08]
    camera.distance, camera.azimuth, camera.elevation = 1.45, 215, -32
    renderer.update_scene(env.data, camera=camera, scene_option=option)
    OUT.mkdir(exist_ok=True)
    Image.fromarray(renderer.render()).save(OUT / "playtable.png")
    static = Image.fromarray(obs["rgb_static"]).resize((400, 400), Image.NEAREST)
    gripper = Image.fromarray(obs["rgb_gripper"]).resize((400, 400), Image.NEAREST)
    both = Image.new("RGB", (810, 400), "white")
    both.paste(static, (0, 0))
    both.paste(gripper, (410, 0))
    both.save(OUT / "cameras.png")


if __name__ == "__main__":
    main()
