"""Arm-away renders (affordance/arm_away.py): the recorded scene with the hand elsewhere, the objects untouched."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from hulc2_app.affordance.arm_away import MIN_DISTANCE_M, build_arm_away, reachable_poses, render_arm_away
from hulc2_app.sim import layout
from hulc2_app.sim.env import PlayTableEnv


@pytest.fixture(scope="module")
def env():
    env = PlayTableEnv()
    yield env
    env.close()


def _patch(image: np.ndarray, uv: tuple[float, float], half: int = 3) -> np.ndarray:
    u, v = int(round(uv[0])), int(round(uv[1]))
    return image[v - half:v + half + 1, u - half:u + half + 1].astype(int)


def test_the_arm_moves_and_the_objects_stay(env):
    env.reset(seed=3)
    state, before, scene = env.get_state(), env.observe()["rgb_static"], env.scene_obs()
    static = env.camera_calibrations()["static"]
    hand_before = static.project(env.tcp_pose()[0])[:2]
    poses = reachable_poses(env, np.random.default_rng(0), count=8)
    assert len(poses.q) == 8
    block = env.block_pose("red")[0]
    arm_q = poses.away_from(block, np.random.default_rng(1))
    after = render_arm_away(env, state, arm_q)
    hand_after = static.project(env.tcp_pose()[0])[:2]
    assert np.linalg.norm(env.tcp_pose()[0] - block) >= MIN_DISTANCE_M
    assert np.array_equal(env.scene_obs(), scene)  # nothing the labels are about has moved
    # where the hand was and where it is now the image changed; the named block's pixels did not
    assert np.abs(_patch(after, hand_before, 12) - _patch(before, hand_before, 12)).mean() > 10
    assert np.abs(_patch(after, hand_after, 12) - _patch(before, hand_after, 12)).mean() > 10
    assert np.abs(_patch(after, static.project(block)[:2]) - _patch(before, static.project(block)[:2])).max() <= 2


def test_a_held_block_goes_with_the_hand(env):
    scene = layout.sample_layout(np.random.default_rng(4))
    env.apply_layout(dataclasses.replace(scene, held="blue", held_pose=(0.45, 0.1, 0.2, 0.0)))
    tcp, rot = env.tcp_pose()
    offset = rot.T @ (env.block_pose("blue")[0] - tcp)
    others = {b: env.block_pose(b)[0] for b in layout.BLOCKS if b != "blue"}
    poses = reachable_poses(env, np.random.default_rng(2), count=4)
    env.pose_arm(poses.q[2], carry="blue")
    tcp, rot = env.tcp_pose()
    assert np.allclose(rot.T @ (env.block_pose("blue")[0] - tcp), offset, atol=1e-9)
    assert all(np.array_equal(env.block_pose(b)[0], p) for b, p in others.items())


def test_renders_are_made_once_and_read_back(tmp_path, monkeypatch):
    from hulc2_app.affordance import arm_away
    from hulc2_app.record.session import EnvRecording

    env = PlayTableEnv()
    session = EnvRecording(env, tmp_path, source="scripted", seed=0)
    session.start(env.observe())
    for _ in range(6):
        obs, info = env.step(np.zeros(7))
        session.step(np.zeros(7), obs, info)
    path = session.close()
    env.close()
    recording, frame = np.array([0, 0, 0]), np.array([2, 4, 2])  # frame 2 twice: one render
    world = np.tile([0.5, 0.0, 0.05], (3, 1))
    made = build_arm_away(["r"], {"r": path}, recording, frame, world, 64, tmp_path / "cache", seed=0)
    assert made.images.shape == (2, 64, 64, 3) and list(made.row) == [0, 1, 0]
    monkeypatch.setattr(arm_away, "render_arm_away", lambda *a: pytest.fail("rendered again"))
    again = build_arm_away(["r"], {"r": path}, recording, frame, world, 64, tmp_path / "cache", seed=0)
    assert np.array_equal(np.asarray(again.images), np.asarray(made.images))
