"""The action heads (heads/action.py) on their own: shapes, padding, seeded sampling, the noise schedule, fitting."""

import pytest
import torch

from magvla_model.config import HeadConfig
from magvla_model.heads.action import HEAD_CLASSES, build_head, cosine_alphas_cumprod

MEMORY_DIM = 24


def _memory(batch: int = 3, length: int = 7) -> tuple[torch.Tensor, torch.Tensor]:
    torch.manual_seed(0)
    memory = torch.randn(batch, length, MEMORY_DIM)
    mask = torch.ones(batch, length, dtype=torch.bool)
    mask[0, :3] = False  # left padding, as the backbones produce
    return memory, mask


@pytest.mark.parametrize("kind", sorted(HEAD_CLASSES))
def test_each_head_samples_a_chunk_and_ignores_the_padding(kind: str) -> None:
    config = HeadConfig(kind=kind, d_model=32, heads=4, chunk=5, dropout=0.0, inference_steps=4)
    torch.manual_seed(0)
    head = build_head(config, MEMORY_DIM).eval()
    memory, mask = _memory()
    with torch.no_grad():
        chunk = head.sample(memory, mask, torch.Generator().manual_seed(3))
        again = head.sample(memory, mask, torch.Generator().manual_seed(3))
        changed = memory.clone()
        changed[0, :3] = 1e3  # only the padded positions
        padded = head.sample(changed, mask, torch.Generator().manual_seed(3))
    assert chunk.shape == (3, 5, 4) and torch.isfinite(chunk).all()
    torch.testing.assert_close(chunk, again)  # seeded: the same noise, the same chunk
    torch.testing.assert_close(padded, chunk)  # padding never reaches the prediction
    loss = head.loss(memory, mask, torch.zeros(3, 5, 4), beta=1.0)
    assert loss.ndim == 0 and float(loss) >= 0


@pytest.mark.parametrize("kind", sorted(HEAD_CLASSES))
def test_each_head_fits_one_target_chunk(kind: str) -> None:
    config = HeadConfig(kind=kind, d_model=32, heads=4, chunk=3, dropout=0.0, inference_steps=8)
    torch.manual_seed(0)
    head = build_head(config, MEMORY_DIM)
    memory, mask = _memory(batch=4)
    target = torch.tensor([[0.5, -0.5, 1.0, 0.0]] * 3).expand(4, 3, 4)
    optimizer = torch.optim.Adam(head.parameters(), lr=3e-3)
    first = None
    for _ in range(150):
        loss = head.loss(memory, mask, target, beta=1.0)
        first = float(loss) if first is None else first
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    assert float(loss) < 0.5 * first


def test_the_cosine_schedule_falls_from_one_towards_zero() -> None:
    alpha_bar = cosine_alphas_cumprod(100)
    assert alpha_bar.shape == (100,) and 0.99 < float(alpha_bar[0]) <= 1.0 and float(alpha_bar[-1]) < 1e-3
    assert bool((alpha_bar[1:] < alpha_bar[:-1]).all())


def test_an_unknown_head_is_not_built() -> None:
    with pytest.raises(ValueError, match="kind"):
        HeadConfig(kind="transformer-xl")
