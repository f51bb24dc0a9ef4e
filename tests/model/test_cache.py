import numpy as np
import pytest
import torch

from magvla_model.cache import FrameFeatureCache
from tests.model.conftest import TINY_BACKBONES, make_policy


@pytest.mark.parametrize("backbone", TINY_BACKBONES)
def test_cached_windows_equal_the_uncached_path(backbone: str) -> None:
    policy = make_policy("act", backbone).eval()
    rng = np.random.default_rng(1)
    frames = rng.integers(0, 255, (8, 56, 56, 3), dtype=np.uint8)
    cache = FrameFeatureCache(policy.backbone, capacity=6)
    state, history = torch.full((1, 4), 5000.0), torch.full((1, 4, 4), 5000.0)
    for t in range(3, 8):
        ids = list(range(t - 3, t + 1))
        window = frames[t - 3 : t + 1]
        cached = cache.window(ids, list(window))
        a, p = policy.predict(None, ["go"], state, history, frame_features=[cached])
        b, q = policy.predict(window[None], ["go"], state, history)
        torch.testing.assert_close(a, b, atol=1e-5, rtol=0)
        torch.testing.assert_close(p, q, atol=1e-5, rtol=0)
    assert cache.misses == 8 and cache.hits == 5 * 4 - 8  # after the first window, 3 of 4 frames come from the cache
