"""The state token and the motion-aware phase head (heads/phase.py)."""

import torch

from magvla_model.config import PhaseHeadConfig
from magvla_model.heads.phase import PhaseHead, StateToken, masked_mean, motion_feature


def test_masked_mean_leaves_the_padding_out() -> None:
    x = torch.tensor([[[1.0, 2.0], [3.0, 4.0], [100.0, 100.0]]])
    mask = torch.tensor([[True, True, False]])
    torch.testing.assert_close(masked_mean(x, mask), torch.tensor([[2.0, 3.0]]))
    assert torch.isfinite(masked_mean(x, torch.zeros_like(mask))).all()  # nothing valid: zeros, not NaN


def test_motion_feature_is_steps_speeds_per_arm_and_net_displacement() -> None:
    history = torch.tensor([[[0.0, 0.0, 0.0, 0.0], [3.0, 4.0, 0.0, 1.0], [3.0, 4.0, 0.0, 3.0]]])  # (1, W=3, 4)
    feature = motion_feature(history)
    assert feature.shape == (1, 2 * 4 + 2 * 2 + 4)
    steps, speeds, net = feature[0, :8], feature[0, 8:12], feature[0, 12:]
    torch.testing.assert_close(steps, torch.tensor([3.0, 4.0, 0.0, 1.0, 0.0, 0.0, 0.0, 2.0]))
    torch.testing.assert_close(speeds, torch.tensor([5.0, 1.0, 0.0, 2.0]))  # left, right arm per step
    torch.testing.assert_close(net, torch.tensor([3.0, 4.0, 0.0, 3.0]))


def test_the_phase_head_reads_motion_and_gives_two_logits_and_phase_tokens() -> None:
    torch.manual_seed(0)
    config = PhaseHeadConfig()
    head = PhaseHead(config, hidden=16, state_dim=4)
    memory, mask = torch.randn(2, 5, 16), torch.ones(2, 5, dtype=torch.bool)
    state = torch.zeros(2, 4)
    still = torch.zeros(2, config.motion_window, 4)
    moving = torch.cumsum(torch.ones(2, config.motion_window, 4), dim=1)
    logits = head(memory, mask, state, still)
    assert logits.shape == (2, 2)
    assert not torch.allclose(head(memory, mask, state, moving), logits)  # the motion reaches the decision
    assert head.token(torch.tensor([0, 1])).shape == (2, 1, 16)
    assert StateToken(4, 16)(state).shape == (2, 1, 16)
