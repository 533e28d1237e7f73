import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from hulc2_app.policy.config import GripperTrainConfig
from hulc2_app.policy.encoders import EncoderError, FeatureEncoders, load_encoder
from hulc2_app.policy.gripper_encoder import egocentric_targets, train_gripper_encoder
from hulc2_app.record.cache import CacheConfig, build_cache
from hulc2_app.record.reader import Recording
from hulc2_app.tasks.catalog import get_task
from hulc2_app.tasks.handover import approach_to_handover
from hulc2_app.tasks.start_states import sample_start
from hulc2_app.training.checkpoint import CheckpointError
from hulc2_app.training.run_folder import read_history

DEMO = Path(__file__).resolve().parents[1] / "models" / "demo-affordance"


@pytest.fixture(scope="module")
def cached(recorded, tmp_path_factory):
    """The recorded session's cache at the default sizes and a gripper encoder trained on it for 40 steps."""
    _, _, path, *_ = recorded
    cache = build_cache(path, tmp_path_factory.mktemp("cache"))
    run = tmp_path_factory.mktemp("runs") / "gripper"
    config = GripperTrainConfig(steps=40, minutes=60.0, batch_size=16, eval_every_steps=10, val_fraction=0.25,
                                device="cpu")
    train_gripper_encoder([cache], run, config, log=None)
    return path, cache, run


def test_the_gripper_encoder_learns_and_is_a_run_folder(cached):
    _, _, run = cached
    history = read_history(run / "metrics.jsonl")
    assert len(history) == 4 and history[-1]["train_loss"] < 0.7 * history[0]["train_loss"]
    assert all(np.isfinite(h["val_loss"]) for h in history)
    meta = json.loads((run / "config.json").read_text())
    assert meta["kind"] == "gripper_encoder" and meta["format_version"] == 1
    assert load_encoder(run).dim == 128


def test_features_of_cached_frames_equal_the_live_path_on_the_recorded_frames(cached):
    path, cache, run = cached
    encoders = FeatureEncoders.load(DEMO, run)
    arrays = encoders.build(cache)
    assert arrays["static"].array.shape == (cache.frames, 512) and arrays["gripper"].array.shape == (cache.frames, 128)
    assert arrays["static"].array.dtype == np.float16
    assert encoders.key("static").endswith("-l2g4") and encoders.key("static") != encoders.key("gripper")
    assert encoders.arrays(cache)["static"].shape == (cache.frames, 512)  # built once, then read
    with Recording(path) as recording:
        for k in (0, cache.frames // 2, cache.frames - 1):
            frame = recording.frame(k, images=True)
            for camera in ("static", "gripper"):
                live = encoders.encode(camera, frame[f"rgb_{camera}"])  # 200 and 84 px, resized as the cache did
                assert live.shape == (encoders.dim(camera),)
                np.testing.assert_allclose(live.astype(np.float16), arrays[camera].array[k], rtol=3e-3, atol=3e-3)
    assert np.abs(np.diff(arrays["static"].array[:: max(1, cache.frames // 4)].astype(float), axis=0)).max() > 0.1


def test_a_retrained_encoder_gets_new_features_beside_the_old_and_a_seed_repeats_its_training(cached, tmp_path):
    _, cache, run = cached
    encoders = FeatureEncoders.load(DEMO, run)
    old = encoders.build(cache)["gripper"]
    config = GripperTrainConfig(steps=3, batch_size=8, eval_every_steps=3, seed=1, val_fraction=0.25, device="cpu")
    for name in ("again", "once more"):
        train_gripper_encoder([cache], tmp_path / name, config, log=None)
    new = FeatureEncoders.load(DEMO, tmp_path / "again").build(cache)["gripper"]
    assert new.encoder_key != old.encoder_key and old.folder.is_dir() and new.folder != old.folder
    assert not np.array_equal(np.asarray(new.array), np.asarray(old.array))
    assert load_encoder(tmp_path / "once more").key == new.encoder_key  # the same weights, byte for byte


def test_the_affordance_encoder_reads_the_gripper_camera_too_and_readouts_are_checked(cached):
    _, cache, _ = cached
    encoder = load_encoder(DEMO, "l3g2")
    assert encoder.dim == 64 * 4 and encoder(np.asarray(cache["rgb_gripper"][:3])).shape == (3, 256)
    with pytest.raises(EncoderError, match="unknown readout 'l9g4'"):
        load_encoder(DEMO, "l9g4")


def test_missing_or_foreign_checkpoints_and_wrong_inputs_are_refused(cached, tmp_path):
    _, cache, run = cached
    with pytest.raises(EncoderError, match="no encoder checkpoint"):
        load_encoder(tmp_path / "nothing")
    old = tmp_path / "old"
    shutil.copytree(run, old)
    meta = json.loads((old / "config.json").read_text())
    (old / "config.json").write_text(json.dumps({**meta, "format_version": 99}))
    with pytest.raises(EncoderError, match="another version .*99"):
        load_encoder(old)
    (old / "config.json").write_text(json.dumps({**meta, "kind": "policy"}))
    with pytest.raises(EncoderError, match="kind 'policy', not a gripper encoder"):
        load_encoder(old)
    (old / "config.json").write_text(json.dumps(meta))
    (old / "model.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="damaged"):
        load_encoder(old)
    affordance = tmp_path / "affordance"
    shutil.copytree(DEMO, affordance)
    meta = json.loads((affordance / "config.json").read_text())
    (affordance / "config.json").write_text(json.dumps({**meta, "format_version": 7}))
    with pytest.raises(CheckpointError, match="another version"):
        load_encoder(affordance)
    encoders = FeatureEncoders.load(DEMO, run)
    with pytest.raises(EncoderError, match=r"uint8 frames of shape \(N, 128, 128, 3\)"):
        encoders.encode_batch("static", np.zeros((2, 200, 200, 3), np.uint8))
    with pytest.raises(EncoderError, match="uint8 \\(H, W, 3\\) image"):
        encoders.encode("gripper", np.zeros((84, 84), np.uint8))
    with pytest.raises(EncoderError, match="no camera 'side'"):
        encoders.key("side")
    other_sizes = FeatureEncoders(encoders.encoders, CacheConfig(static_size=96))
    with pytest.raises(EncoderError, match="cache the recording at their sizes"):
        other_sizes.build(cache)


def test_egocentric_targets_put_the_block_under_the_hand_at_the_handover(physics_env):
    task = get_task("lift_blue_block_table")
    rng = np.random.default_rng(4)
    physics_env.reset(scene=sample_start(task, rng))
    approach_to_handover(physics_env, task, rng)
    obs = physics_env.observe()
    targets, weights = egocentric_targets(obs["robot_obs"][None], obs["scene_obs"][None])
    blue = targets[0, 3:6]  # the second block, in the hand's frame: its z axis points down
    np.testing.assert_allclose(blue, [0.0, 0.0, 0.06], atol=0.012)
    assert weights[0, 3] > 0.6 > weights[0, 3 * 4]  # near: heavy; the door knob, far away: light
    assert targets[0, -1] == pytest.approx(physics_env.tcp_pose()[0][2], abs=1e-5)


def test_a_policy_finds_its_encoders_from_any_folder(tmp_path, monkeypatch):
    """The demo policy's config.json names its encoders relative to the repository ("models/demo-affordance"):
    run from elsewhere, they are found beside the policy run, and a copied models folder uses its own copies."""
    from hulc2_app.policy.checkpoint import read_config
    from hulc2_app.policy.encoders import encoder_folder

    models = Path(__file__).parents[1] / "models"
    copy = tmp_path / "moved"
    for name in ("demo-policy", "demo-affordance", "demo-gripper-encoder"):
        shutil.copytree(models / name, copy / name)
    monkeypatch.chdir(tmp_path)
    run = copy / "demo-policy"
    assert encoder_folder("models/demo-affordance", run) == copy / "demo-affordance"
    assert encoder_folder("nowhere/gone", run) == Path("nowhere/gone")  # loading it then says it is missing
    encoders = FeatureEncoders.for_policy(read_config(run), run)
    assert encoders is not None and encoders.dim("static") > 0


def test_a_minutes_budget_stops_the_gripper_encoder_before_it_would_overrun(cached, tmp_path):
    _, cache, _ = cached
    config = GripperTrainConfig(steps=400, minutes=1e-4, batch_size=8, eval_every_steps=100, val_fraction=0.25,
                                device="cpu")
    best = train_gripper_encoder([cache], tmp_path / "short", config, log=None)
    history = read_history(tmp_path / "short" / "metrics.jsonl")
    assert [h["step"] for h in history] == [1] and best["step"] == 1, "validated once, at the budget"
