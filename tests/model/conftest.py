import numpy as np
import pytest
import torch

from magvla_model.config import BackboneConfig, HeadConfig, PolicyConfig
from magvla_model.policy import MagVLAPolicy, NormStats

STATS = NormStats([5000.0] * 4, [100.0] * 4, [0.0] * 4, [20.0] * 4)


TINY_BACKBONES = ["qwen2.5-vl-tiny", "gemma3-tiny", "minicpm-v-tiny"]


def make_policy(kind: str = "act", backbone: str = "qwen2.5-vl-tiny") -> MagVLAPolicy:
    torch.manual_seed(0)
    config = PolicyConfig(backbone=BackboneConfig(name=backbone), head=HeadConfig(kind=kind, d_model=64, heads=4))
    return MagVLAPolicy(config, STATS)


@pytest.fixture(scope="module")
def batch() -> dict:
    rng = np.random.default_rng(0)
    g = torch.Generator().manual_seed(0)
    return {
        "frames": rng.integers(0, 255, (3, 4, 56, 56, 3), dtype=np.uint8),
        "prompts": ["Push the cargo into the top outlet.", "Bring the cargo to the upper-left pocket.", "Go."],
        "state": torch.randn(3, 4, generator=g) * 100 + 5000,
        "state_history": torch.randn(3, 4, 4, generator=g) * 100 + 5000,
        "actions": torch.randn(3, 5, 4, generator=g) * 20,
        "phase": torch.tensor([0, 1, 1]),
    }
