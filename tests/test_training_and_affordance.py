"""Training as a child process, the runs folder, and affordance predictions in the app (no browser)."""

import json
import shutil
import time

import numpy as np
import pytest
import torch
from helpers import wait_for

from hulc2_app.affordance.config import AffordanceConfig
from hulc2_app.affordance.model import AffordanceNet
from hulc2_app.affordance.runs import active_run, list_runs, set_active
from hulc2_app.training.checkpoint import CheckpointError, load_weights, save_weights
from hulc2_app.training.settings import ConfigError
from hulc2_app.ui.controller import AppController, UserError
from hulc2_app.ui.images import heat_overlay

TINY = {"epochs": 1, "image_size": 64, "width": 8, "val_fraction": 0.45}


@pytest.fixture(scope="module")
def app(recorded, tmp_path_factory):
    """An app on a copy of the labelled recording, with an empty models folder."""
    folder = tmp_path_factory.mktemp("train-app")
    shutil.copytree(recorded[0], folder / "recordings")
    controller = AppController(folder / "recordings", models=folder / "models")
    controller.start()
    yield controller
    controller.close()


def test_predicting_without_a_model_says_what_to_do(app):
    with pytest.raises(UserError, match="no trained affordance model yet"):
        app.predict_affordance("lift the red block")


def test_a_training_job_runs_to_the_end_and_its_model_predicts(app, recorded):
    seen = []
    app.models.job_listeners.append(lambda job: seen.append((job.state, job.progress)))
    job = app.models.start_training(name="tiny", **TINY)
    with pytest.raises(UserError, match="still running"):
        app.models.start_training(name="other", **TINY)
    assert job.wait(300) == "done", list(job.log)
    assert job.progress == 1.0 and job.losses and len(job.evals) == 1 and job.result["best"]
    assert "epoch 1: train loss" in "\n".join(job.log) and " px, " in "\n".join(job.log)
    assert seen[-1] == ("done", 1.0) and any(state == "running" for state, _ in seen)
    runs = app.models.runs()
    assert [r.name for r in runs] == ["tiny"] and runs[0].usable and len(runs[0].history) == 1
    assert app.models.active_run().name == "tiny"  # the newest usable run, until one is chosen
    with pytest.raises(UserError, match="exists"):
        app.models.start_training(name="tiny", **TINY)

    live = app.predict_affordance("  lift the   red block ")
    assert live.text == "lift the red block" and live.frame is None and live.label is None
    assert live.prediction.heatmap.shape == (200, 200) and abs(live.prediction.heatmap.sum() - 1) < 1e-3
    assert np.all(np.isfinite(live.prediction.world)) and live.prediction.sigma > 0

    app.recordings.open_recording(recorded[2])
    labelled = sorted(app.recordings.frame_labels())
    view = app.predict_affordance("lift the red block", frame=labelled[0])
    label = app.recordings.frame_labels()[labelled[0]]
    assert view.label is not None and np.array_equal(view.label.static_uv, label.static_uv)
    assert np.isfinite(view.label_error_px)
    for text, message in (("", "empty"), ("x" * 501, "at most")):
        with pytest.raises(UserError, match=message):
            app.predict_affordance(text)
    with pytest.raises(UserError, match="outside|frames"):
        app.predict_affordance("lift the red block", frame=10**6)


def test_a_failing_job_shows_its_error_and_cancel_stops_a_job(app, tmp_path):
    from hulc2_app.ui.train_job import TrainingJob, TrainOptions

    empty = tmp_path / "empty"
    empty.mkdir()
    job = TrainingJob(TrainOptions(recordings=str(empty), out=str(tmp_path / "run")))
    assert job.wait(120) == "failed"
    assert "no affordance labels" in job.error, job.error

    for bad, message in (({"data_fraction": 1.5}, "data fraction must be"), ({"image_size": 50}, "multiple of 32"),
                         ({"colour": 1}, "no such setting")):
        with pytest.raises(ConfigError, match=message):  # checked by the config, before a child starts
            app.models.start_training(name="bad", **bad)
    assert not (app.models.models_dir / "bad").exists()

    long = app.models.start_training(name="long", epochs=500, image_size=64, width=8, val_fraction=0.45)
    wait_for(lambda: long.losses, timeout=120, what="the first training step")
    app.models.cancel_training()
    assert long.wait(30) == "cancelled"
    with pytest.raises(UserError, match="no training"):
        app.models.cancel_training()


def test_runs_folder_active_choice_and_bad_checkpoints(tmp_path):
    model = AffordanceConfig(image_size=64, width=8)
    for name in ("a", "b"):
        folder = tmp_path / name
        folder.mkdir()
        (folder / "config.json").write_text(json.dumps({"kind": "affordance", "format_version": 1,
                                                        "model": model.to_dict()}))
        save_weights(AffordanceNet(model), folder / "model.pt")
        (folder / "metrics.json").write_text(json.dumps({"val_pixel_error": 3.0, "val_depth_error_m": 0.02}))
        time.sleep(0.01)
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "config.json").write_text("{not json")
    (broken / "model.pt").write_bytes(b"")
    runs = list_runs(tmp_path)
    assert {r.name for r in runs} == {"a", "b", "broken"}
    assert not next(r for r in runs if r.name == "broken").usable
    assert active_run(tmp_path).name == next(r.name for r in runs if r.usable)
    set_active(tmp_path, "a")
    assert active_run(tmp_path).name == "a"
    with pytest.raises(CheckpointError, match="not valid JSON"):
        set_active(tmp_path, "broken")
    with pytest.raises(CheckpointError, match="no run called"):
        set_active(tmp_path, "missing")
    assert active_run(tmp_path).name == "a", "a refused choice keeps the previous one"


def test_half_precision_weights_predict_like_the_trained_model(tmp_path):
    torch.manual_seed(0)
    config = AffordanceConfig(image_size=64, width=8)
    model = AffordanceNet(config).eval()
    save_weights(model, tmp_path / "model.pt")
    loaded = AffordanceNet(config).eval()
    load_weights(loaded, tmp_path / "model.pt")
    image, language = torch.rand(2, 3, 64, 64), torch.randn(2, 384)
    with torch.no_grad():
        a, b = model(image, language), loaded(image, language)
    assert torch.equal(a[0].flatten(1).argmax(1), b[0].flatten(1).argmax(1))
    assert torch.allclose(a[1], b[1], atol=1e-2)
    assert not list(tmp_path.glob("*.tmp"))


def test_heat_overlay_colours_the_peak_and_leaves_the_rest():
    image = np.full((20, 20, 3), 100, np.uint8)
    heat = np.zeros((20, 20))
    heat[5, 7] = 1.0
    out = heat_overlay(image, heat)
    assert not np.array_equal(out[5, 7], image[5, 7]) and np.array_equal(out[15, 15], image[15, 15])
    assert np.array_equal(heat_overlay(image, np.full((20, 20), 1 / 400)), image), "a flat heatmap marks nothing"


def test_the_demo_checkpoint_points_at_the_named_block_in_new_scenes(render_env):
    """The shipped model (README: how it was made) on start scenes it never saw, robot at home."""
    from pathlib import Path

    from hulc2_app.affordance.evaluate import BlockSegmenter, distance_to_mask
    from hulc2_app.affordance.predict import AffordancePredictor

    predictor = AffordancePredictor(Path(__file__).parents[1] / "models" / "demo-affordance")
    calibration = render_env.camera_calibrations()["static"]
    segmenter = BlockSegmenter(render_env, ("red", "blue"))
    hits, tried = 0, 0
    try:
        for seed in range(1000, 1012):
            obs = render_env.reset(seed=seed)
            masks = segmenter.masks(render_env.get_state())
            if masks.reshape(2, -1).sum(axis=1).min() < 20:
                continue
            for i, block in enumerate(("red", "blue")):
                pixel = predictor.predict(obs["rgb_static"], f"lift the {block} block", calibration).pixel
                hits += distance_to_mask(pixel, masks[i]) <= 3.0
                tried += 1
    finally:
        segmenter.close()
    assert tried >= 8 and hits / tried >= 0.75, (hits, tried)
