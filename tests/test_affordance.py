import json
import subprocess
import sys

import numpy as np
import pytest
import torch

from hulc2_app.affordance.model import AffordanceConfig, AffordanceNet, affordance_loss
from hulc2_app.affordance.predict import AffordancePredictor, CheckpointError

TINY = AffordanceConfig(image_size=64, width=8, decoder_channels=(64, 32, 16, 8, 4))


def test_shapes_follow_the_reference_layout():
    model = AffordanceNet(AffordanceConfig())
    logits, mu, log_sigma = model(torch.rand(2, 3, 128, 128), torch.randn(2, 384))
    assert logits.shape == (2, 128, 128) and mu.shape == log_sigma.shape == (2,)
    assert len(model.film) == 3, "language conditions the first three decoder blocks"


def test_it_learns_to_point_at_the_named_object():
    """Two coloured squares per image; the 'instruction' names one. The argmax must land on it."""
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    n, size = 64, 64
    images = np.full((n, size, size, 3), 200, np.uint8)
    uv, which = np.zeros((n, 2), np.float32), rng.integers(0, 2, n)
    for i in range(n):
        spots = rng.choice(np.arange(8, size - 8, 4), size=(2, 2), replace=False)
        for k, color in enumerate(((220, 30, 30), (30, 30, 220))):
            x, y = spots[k]
            images[i, y - 4:y + 4, x - 4:x + 4] = color
        uv[i] = spots[which[i]]
    language = np.zeros((n, 384), np.float32)
    language[np.arange(n), which] = 1.0
    model = AffordanceNet(TINY)
    optimiser = torch.optim.Adam(model.parameters(), lr=3e-3)
    x = torch.from_numpy(images).permute(0, 3, 1, 2).float() / 255
    lang, target = torch.from_numpy(language), torch.from_numpy(uv)
    depth = torch.zeros(n)
    for _ in range(150):
        logits, mu, log_sigma = model(x, lang)
        loss, _, _ = affordance_loss(logits, mu, log_sigma, target, depth)
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
    model.eval()
    with torch.no_grad():
        flat = model(x, lang)[0].flatten(1).argmax(1)
    pred = torch.stack([flat % size, flat // size], 1).numpy()
    assert np.median(np.linalg.norm(pred - uv, axis=1)) < 4.0


def test_train_and_predict_from_the_command_line(recorded, tmp_path):
    folder = recorded[0]
    out = tmp_path / "run"
    result = subprocess.run([sys.executable, "-m", "hulc2_app.cli", "train", "affordance", "--recordings", str(folder),
                             "--epochs", "2", "--size", "64", "--width", "8", "--batch", "8", "--val-fraction", "0.45",
                             "--out", str(out), "--json"],
                            capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-2000:]
    report = json.loads(result.stdout)
    assert report["train_samples"] > 0 and report["val_samples"] > 0
    assert {"val_pixel_error", "val_depth_error_m", "train_loss"} <= set(report["best"])
    lines = (out / "metrics.jsonl").read_text().splitlines()
    assert len(lines) == 2 and json.loads((out / "config.json").read_text())["train"]["seed"] == 0
    path = recorded[2]
    result = subprocess.run([sys.executable, "-m", "hulc2_app.cli", "predict", "affordance", "--checkpoint", str(out),
                             "--recording", str(path), "--frame", "10", "--text", "lift the red block", "--json"],
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-2000:]
    prediction = json.loads(result.stdout)
    assert 0 <= prediction["pixel"][0] < 200 and prediction["sigma"] > 0 and len(prediction["world"]) == 3
    result = subprocess.run([sys.executable, "-m", "hulc2_app.cli", "evaluate", "affordance", "--checkpoint", str(out),
                             "--recordings", str(folder), "--json"], capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-2000:]
    report = json.loads(result.stdout)
    assert report["val_samples"] > 0 and report["val_pixel_error"] >= 0
    language = report["language"]
    assert set(language["rates"]) == {"red", "blue"} and 0 <= language["rate"] <= 1 and language["frames"] >= 0


def test_block_segmentation_finds_a_block_where_it_projects(physics_env):
    from hulc2_app.affordance.evaluate import BlockSegmenter, distance_to_mask

    env = physics_env
    env.reset(seed=0)
    segmenter = BlockSegmenter(env, ("red", "blue"))
    try:
        masks = segmenter.masks(env.get_state())
    finally:
        segmenter.close()
    calibration = env.camera_calibrations()["static"]
    for i, block in enumerate(("red", "blue")):
        uv = calibration.project(env.block_pose(block)[0])
        if masks[i].sum() > 20:  # on view from this seed's layout
            assert distance_to_mask(uv, masks[i]) < 3.0, block
    assert masks.any() and not (masks[0] & masks[1]).any()


def test_a_checkpoint_from_another_version_is_refused(tmp_path):
    (tmp_path / "config.json").write_text(json.dumps({"kind": "affordance", "format_version": 999}))
    (tmp_path / "model.pt").write_bytes(b"")
    with pytest.raises(CheckpointError, match="another version"):
        AffordancePredictor(tmp_path, encoder=object())


def test_random_shift_moves_the_label_with_the_image():
    from hulc2_app.affordance.train import random_shift

    image = torch.zeros(4, 3, 32, 32)
    uv = torch.tensor([[10.0, 12.0]] * 4)
    image[:, :, 12, 10] = 1.0
    shifted, moved = random_shift(image, uv, 4, np.random.default_rng(0))
    for i in range(4):
        u, v = moved[i].long().tolist()
        assert shifted[i, 0, v, u] == 1.0 and shifted[i, 0].sum() == 1.0


def test_counterfactual_instructions_recolour_the_named_object():
    from hulc2_app.affordance.counterfactual import counterfactuals

    assert counterfactuals("lift the red block from the table") == [
        "lift the blue block from the table", "lift the pink block from the table"]
    assert counterfactuals("press the red button to switch the red light on") == [
        "press the green button to switch the green light on", "press the blue button to switch the blue light on"]
    assert counterfactuals("open the drawer") == [] and counterfactuals("the red drawer") == []


def test_counterfactual_loss_wants_the_named_instruction_likelier_at_the_label():
    from hulc2_app.affordance.model import counterfactual_loss

    uv = torch.tensor([[10.0, 20.0]])
    at_label, elsewhere = torch.zeros(1, 32, 32), torch.zeros(1, 32, 32)
    at_label[0, 20, 10] = 10.0
    elsewhere[0, 5, 28] = 10.0
    right, wrong = counterfactual_loss(at_label, elsewhere, uv), counterfactual_loss(elsewhere, at_label, uv)
    assert right < 0.01 and wrong > 5.0
