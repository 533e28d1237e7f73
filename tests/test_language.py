import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from hulc2_app.language import DEFAULT_MODEL, SentenceEncoder, shared_encoder


def test_packaged_encoder_loads_offline_and_caches():
    assert os.environ.get("HF_HUB_OFFLINE") == "1"
    encoder = SentenceEncoder(DEFAULT_MODEL)
    assert encoder.dim == 384
    texts = ["lift the red block", "pick up the red block", "open the drawer"]
    vectors = encoder.encode(texts)
    assert vectors.shape == (3, 384) and vectors.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(vectors, axis=1), 1.0, atol=1e-5)
    assert vectors[0] @ vectors[1] > vectors[0] @ vectors[2] + 0.2, "paraphrases are closer than other tasks"
    again = encoder.encode(["open the drawer", "lift the red block"])
    np.testing.assert_array_equal(again, vectors[[2, 0]])
    assert encoder.encode([]).shape == (0, 384)


def test_one_shared_encoder_serves_many_threads():
    """The app's judge, predictor and agents share one encoder; encoding from threads at once gives each its own
    sentences' vectors."""
    encoder = shared_encoder()
    assert shared_encoder(DEFAULT_MODEL) is encoder
    texts = [f"push the block {i} times" for i in range(24)]
    alone = SentenceEncoder(DEFAULT_MODEL).encode(texts)
    with ThreadPoolExecutor(4) as pool:
        parts = list(pool.map(lambda i: encoder.encode(texts[i::4]), range(4)))
    for i, part in enumerate(parts):
        np.testing.assert_allclose(part, alone[i::4], atol=1e-5)
