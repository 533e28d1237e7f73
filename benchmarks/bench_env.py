"""Play table speed: env steps/s with both cameras, physics-only steps/s, IK solve and render times.

Run: python benchmarks/bench_env.py  (prints medians over repeated blocks, measured in this one run)
"""

from __future__ import annotations

import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from hulc2_app.config import SimConfig  # noqa: E402
from hulc2_app.sim.cameras import CameraRenderer  # noqa: E402
from hulc2_app.sim.controller import HOME_ARM_Q, IKController  # noqa: E402
from hulc2_app.sim.env import PlayTableEnv  # noqa: E402
from hulc2_app.sim.rotations import mat_to_quat, top_down  # noqa: E402
from hulc2_app.sim.scene import load_scene_model  # noqa: E402

BLOCKS, BLOCK_STEPS = 11, 60


def _median_rate(env: PlayTableEnv, rng: np.random.Generator) -> float:
    """Median steps/s over blocks of random rel actions (the robot wanders, the cameras render)."""
    rates = []
    for block in range(BLOCKS):
        env.reset(seed=block)
        actions = np.concatenate([rng.uniform(-0.6, 0.6, (BLOCK_STEPS, 6)), rng.choice([-1.0, 1.0], (BLOCK_STEPS, 1))], 1)
        start = time.perf_counter()
        for action in actions:
            env.step(action)
        rates.append(BLOCK_STEPS / (time.perf_counter() - start))
    return float(np.median(rates))


def _render_ms(renderer: CameraRenderer, data: mujoco.MjData, repeats: int = 300) -> float:
    """Median ms per render call, after a warm-up (one GL context at a time: switching costs)."""
    for _ in range(20):
        renderer.render(data)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        renderer.render(data)
        times.append(time.perf_counter() - start)
    renderer.close()
    return float(np.median(times) * 1e3)


def main() -> None:
    rng = np.random.default_rng(0)
    cfg = SimConfig()
    env = PlayTableEnv(cfg)
    with_cameras = _median_rate(env, rng)
    env.close()
    physics_only = _median_rate(PlayTableEnv(SimConfig(render=False)), rng)

    ik = IKController()
    times = []
    q = HOME_ARM_Q.copy()
    for _ in range(1000):
        target = rng.uniform([0.3, -0.3, 0.05], [0.65, 0.3, 0.35])
        quat = mat_to_quat(top_down(rng.uniform(-1.5, 2.5)))
        start = time.perf_counter()
        q = ik.step(q, 0.04, target, quat, 1 / 15)
        times.append(time.perf_counter() - start)
    ik_ms = float(np.median(times) * 1e3)

    model = load_scene_model()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    static_ms = _render_ms(CameraRenderer(model, (cfg.static_camera,)), data)
    gripper_ms = _render_ms(CameraRenderer(model, (cfg.gripper_camera,)), data)
    both_ms = _render_ms(CameraRenderer(model, (cfg.static_camera, cfg.gripper_camera)), data)
    full = load_scene_model()
    full.vis.quality.offsamples = 4
    full_data = mujoco.MjData(full)
    mujoco.mj_forward(full, full_data)
    full_ms = _render_ms(CameraRenderer(full, (cfg.static_camera, cfg.gripper_camera), cheap=False), full_data, 30)

    print(f"env steps/s, both cameras (15 Hz control): {with_cameras:8.1f}  ({with_cameras / cfg.control_hz:.1f}x real time)")
    print(f"env steps/s, physics only:                 {physics_only:8.1f}  ({physics_only / cfg.control_hz:.1f}x real time)")
    print(f"IK solve median:                           {ik_ms:8.3f} ms")
    print(f"render static 200x200 (low-poly):          {static_ms:8.2f} ms")
    print(f"render gripper 84x84 (low-poly):           {gripper_ms:8.2f} ms")
    print(f"render both, one scene update:             {both_ms:8.2f} ms")
    print(f"render both, full meshes+shadows+MSAA:     {full_ms:8.2f} ms  ({full_ms / both_ms:.0f}x slower)")


if __name__ == "__main__":
    main()
