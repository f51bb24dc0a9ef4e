"""State token and motion-aware phase head.

state s_t (B, 4) normalised ──► Linear ──► e_s (B, 1, D), appended: H~ = [H; e_s]
masked mean of H~ (B, D) ┐
s_t (B, 4)               ├─► MLP ─► phase logits (B, 2)
motion(s_{t-W+1..t})     ┘   motion = per-step differences (W-1, 4), their norms per arm, net displacement
chosen phase ─► learned phase token z (B, 1, D), prepended: memory = [z; H~]
"""

from __future__ import annotations

import torch
from torch import nn

from magvla_model.config import PhaseHeadConfig


def masked_mean(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean over valid tokens: x (B, L, D), mask (B, L) bool -> (B, D)."""
    w = mask.to(x.dtype).unsqueeze(-1)
    return (x * w).sum(1) / w.sum(1).clamp_min(1.0)


def motion_feature(history: torch.Tensor) -> torch.Tensor:
    """(B, W, 4) normalised states -> (B, (W-1)*4 + 2*(W-1) + 4) motion cues."""
    d = history[:, 1:] - history[:, :-1]  # (B, W-1, 4)
    speeds = torch.stack([d[..., :2].norm(dim=-1), d[..., 2:].norm(dim=-1)], dim=-1)  # (B, W-1, 2)
    net = history[:, -1] - history[:, 0]  # (B, 4)
    return torch.cat([d.flatten(1), speeds.flatten(1), net], dim=-1)


class StateToken(nn.Module):
    def __init__(self, state_dim: int, hidden: int) -> None:
        super().__init__()
        self.proj = nn.Linear(state_dim, hidden)

    def forward(self, state: torch.Tensor) -> torch.Tensor:
        return self.proj(state).unsqueeze(1)  # (B, 1, D)


class PhaseHead(nn.Module):
    def __init__(self, config: PhaseHeadConfig, hidden: int, state_dim: int) -> None:
        super().__init__()
        self.config = config
        w = config.motion_window
        motion_dim = (w - 1) * state_dim + 2 * (w - 1) + state_dim
        self.mlp = nn.Sequential(
            nn.Linear(hidden + state_dim + motion_dim, config.hidden),
            nn.GELU(),
            nn.Linear(config.hidden, config.hidden),
            nn.GELU(),
            nn.Linear(config.hidden, 2),
        )
        self.phase_tokens = nn.Embedding(2, hidden)

    def forward(
        self, memory: torch.Tensor, mask: torch.Tensor, state: torch.Tensor, history: torch.Tensor
    ) -> torch.Tensor:
        """Phase logits (B, 2)."""
        pooled = masked_mean(memory, mask).to(state.dtype)
        return self.mlp(torch.cat([pooled, state, motion_feature(history)], dim=-1))

    def token(self, phase: torch.Tensor) -> torch.Tensor:
        return self.phase_tokens(phase).unsqueeze(1)  # (B, 1, D)
