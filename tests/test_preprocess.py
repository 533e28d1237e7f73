"""One way into the affordance model and one way out: a live frame reaches the model as its cached copy did
in training, and the pixel, the depth and the 3D point of a prediction come from the same heatmap cell."""

import numpy as np
import torch
from torch.nn import functional as F

from hulc2_app.affordance.config import AffordanceConfig
from hulc2_app.affordance.preprocess import STATIC_PIXELS, decode_pixel, preprocess, to_model_pixels
from hulc2_app.record.cache import CacheConfig, build_cache
from hulc2_app.record.reader import Recording


def test_a_cached_frame_and_the_same_frame_live_give_the_same_input(recorded, tmp_path):
    path = recorded[2]
    size = AffordanceConfig().image_size
    cached = build_cache(path, tmp_path, CacheConfig(static_size=size))
    with Recording(path) as recording:
        frames = [recording.frame(k)["rgb_static"] for k in (0, 40, len(recording) - 1)]
    for k, frame in zip((0, 40, cached.frames - 1), frames, strict=True):
        assert frame.shape == (STATIC_PIXELS, STATIC_PIXELS, 3)
        training, live = preprocess(cached["rgb_static"][k], size), preprocess(frame, size)
        assert live.shape == (1, 3, size, size) and live.dtype == torch.float32 and 0 <= live.min() <= live.max() <= 1
        torch.testing.assert_close(live, training, rtol=0, atol=1e-6)
        # the old live path (F.interpolate, no antialias) differed from what training saw
        old = F.interpolate(torch.from_numpy(np.array(frame)).permute(2, 0, 1)[None].float() / 255, size=(size, size),
                            mode="bilinear", align_corners=False)
        assert (old - training).abs().max() > 0.05
    batch = preprocess(np.stack(frames), size)
    assert batch.shape == (3, 3, size, size) and torch.equal(batch[1:2], preprocess(frames[1], size))


def test_the_pixel_is_the_centre_of_the_argmax_cell_in_the_static_image():
    logits = torch.zeros(2, 64, 64)
    logits[0, 20, 10] = 5.0  # row v = 20, column u = 10
    logits[1, 63, 0] = 5.0
    scale = STATIC_PIXELS / 64
    np.testing.assert_allclose(decode_pixel(logits), [[10.5 * scale, 20.5 * scale], [0.5 * scale, 63.5 * scale]])
    np.testing.assert_allclose(to_model_pixels(decode_pixel(logits), 64), [[10.5, 20.5], [0.5, 63.5]])


def test_a_prediction_reads_its_depth_and_point_at_its_pixel(tmp_path):
    """predict() = preprocess + model + decode_pixel: the pixel is evaluation's, the depth the pixel head's
    at that same pixel, the 3D point the pixel deprojected at that depth."""
    import json
    from types import SimpleNamespace

    from hulc2_app.affordance.model import AffordanceNet
    from hulc2_app.affordance.predict import AffordancePredictor
    from hulc2_app.affordance.runs import FORMAT_VERSION
    from hulc2_app.sim.cameras import CameraCalibration
    from hulc2_app.training.checkpoint import save_weights

    torch.manual_seed(0)
    config = AffordanceConfig(image_size=64, width=8)
    model = AffordanceNet(config).eval()
    (tmp_path / "config.json").write_text(json.dumps({
        "format_version": FORMAT_VERSION, "kind": "affordance", "language_model": "toy", "depth_mean": 1.0,
        "depth_std": 0.1, "model": config.to_dict(), "train": {}}))
    save_weights(model, tmp_path / "model.pt")
    language = np.random.default_rng(0).standard_normal((1, 384)).astype(np.float32)
    predictor = AffordancePredictor(tmp_path, encoder=SimpleNamespace(encode=lambda texts: language), device="cpu")
    frame = np.random.default_rng(1).integers(0, 255, (200, 200, 3), dtype=np.uint8)
    calibration = CameraCalibration("static", 200, 200, 40.0, np.eye(4))
    prediction = predictor.predict(frame, "lift the red block", calibration)

    image = preprocess(frame, 64)
    with torch.no_grad():
        logits = predictor.model(image, torch.from_numpy(language))[0]
        pixel = decode_pixel(logits)[0]
        mu = predictor.model(image, torch.from_numpy(language), torch.from_numpy(to_model_pixels(pixel, 64))[None])[1]
    np.testing.assert_allclose(prediction.pixel, pixel)
    assert abs(prediction.depth - (float(mu[0]) * 0.1 + 1.0)) < 1e-5
    np.testing.assert_allclose(prediction.world, calibration.deproject(pixel[0], pixel[1], prediction.depth), atol=1e-6)
    assert prediction.heatmap.shape == (200, 200) and abs(prediction.heatmap.sum() - 1) < 1e-4
    v, u = np.unravel_index(np.argmax(prediction.heatmap), prediction.heatmap.shape)
    assert np.hypot(u + 0.5 - pixel[0], v + 0.5 - pixel[1]) <= 1.5, "the shown heatmap peaks where the pixel is"
