"""Frame-feature cache: each frame's vision features are computed once and reused by later windows.

With a 4-frame history, consecutive control steps share 3 of their 4 frames; the vision tower sees each frame
alone, so its features can be kept and the window assembled from the cache. Exact: the output equals the
uncached path (``tests/model/test_cache.py``, 1e-5).
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Hashable, Sequence
from typing import Any

import numpy as np
import torch

from magvla_data.errors import BadInput


class FrameFeatureCache:
    """LRU map from a frame id to its vision features (tokens, D).

    Args:
        backbone: The backbone whose vision tower encodes frames.
        capacity: Frames kept (a few more than the history is enough for closed-loop control).
    """

    def __init__(self, backbone: Any, capacity: int = 16) -> None:
        if capacity < 1:
            raise BadInput("FrameFeatureCache capacity must be >= 1")
        self.backbone = backbone
        self.capacity = capacity
        self._store: OrderedDict[Hashable, torch.Tensor] = OrderedDict()
        self.hits = 0
        self.misses = 0

    def window(self, ids: Sequence[Hashable], frames: Sequence[np.ndarray]) -> list[torch.Tensor]:
        """Features of one window of frames (ids[i] names frames[i]); only unseen frames are encoded."""
        first: dict[Hashable, int] = {}
        for i, key in enumerate(ids):  # a window may repeat a frame (an episode's start): encode it once
            if key not in self._store:
                first.setdefault(key, i)
        missing = list(first.values())
        if missing:
            encoded = self.backbone.encode_frames(np.stack([frames[i] for i in missing]))
            for i, features in zip(missing, encoded, strict=True):
                self._store[ids[i]] = features
        self.misses += len(missing)
        self.hits += len(ids) - len(missing)  # repeats within the window count as hits
        out = []
        for key in ids:
            self._store.move_to_end(key)
            out.append(self._store[key])
        while len(self._store) > self.capacity:
            self._store.popitem(last=False)
        return out

    def clear(self) -> None:
        self._store.clear()
