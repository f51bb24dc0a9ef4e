"""Action heads on the phase-conditioned memory (B, M, D) -> a (K, 4) chunk of normalised action deltas.

ACT (the paper's): K learned DETR queries, a 2-layer transformer decoder cross-attending to the memory,
    one pass, SmoothL1 on the chunk.
MLP: masked mean of the memory -> MLP -> K*4, SmoothL1.
Diffusion Policy: a transformer denoiser (a 1-D conv UNet does not fit a 5-step horizon) predicting the noise;
    DDPM training over ``diffusion_steps`` with the squared-cosine schedule, DDIM sampling in ``inference_steps``.
Flow matching (pi0 / SmolVLA style): x_t = t * noise + (1 - t) * actions, target noise - actions,
    t ~ Beta(1.5, 1); Euler integration from t = 1 to 0 in ``inference_steps`` steps.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod

import torch
import torch.nn.functional as F
from torch import nn

from magvla_model.config import HeadConfig
from magvla_model.heads.phase import masked_mean


def _decoder(config: HeadConfig) -> nn.TransformerDecoder:
    layer = nn.TransformerDecoderLayer(
        config.d_model, config.heads, 4 * config.d_model, config.dropout, batch_first=True, norm_first=True
    )
    return nn.TransformerDecoder(layer, config.layers)


class ActionHead(nn.Module, ABC):
    """Common part: project the memory to the head width; ``loss`` trains, ``sample`` predicts a chunk."""

    def __init__(self, config: HeadConfig, memory_dim: int) -> None:
        super().__init__()
        self.config = config
        self.memory_proj = nn.Linear(memory_dim, config.d_model)

    @abstractmethod
    def loss(self, memory: torch.Tensor, mask: torch.Tensor, actions: torch.Tensor, beta: float) -> torch.Tensor:
        """Training objective on normalised actions (B, K, 4)."""

    @abstractmethod
    def sample(self, memory: torch.Tensor, mask: torch.Tensor, generator: torch.Generator | None) -> torch.Tensor:
        """A normalised chunk (B, K, 4)."""


class ACTHead(ActionHead):
    def __init__(self, config: HeadConfig, memory_dim: int) -> None:
        super().__init__(config, memory_dim)
        self.queries = nn.Parameter(torch.randn(config.chunk, config.d_model) * 0.02)
        self.decoder = _decoder(config)
        self.out = nn.Linear(config.d_model, config.action_dim)

    def predict(self, memory: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        mem = self.memory_proj(memory)  # (B, M, d)
        q = self.queries.unsqueeze(0).expand(mem.shape[0], -1, -1)  # (B, K, d)
        return self.out(self.decoder(q, mem, memory_key_padding_mask=~mask))  # (B, K, 4)

    def loss(self, memory, mask, actions, beta):
        return F.smooth_l1_loss(self.predict(memory, mask), actions, beta=beta)

    def sample(self, memory, mask, generator):
        return self.predict(memory, mask)


class MLPHead(ActionHead):
    def __init__(self, config: HeadConfig, memory_dim: int) -> None:
        super().__init__(config, memory_dim)
        self.mlp = nn.Sequential(
            nn.Linear(config.d_model, 2 * config.d_model),
            nn.GELU(),
            nn.Dropout(config.dropout),
            nn.Linear(2 * config.d_model, config.chunk * config.action_dim),
        )

    def predict(self, memory, mask):
        pooled = masked_mean(self.memory_proj(memory), mask)
        return self.mlp(pooled).view(-1, self.config.chunk, self.config.action_dim)

    def loss(self, memory, mask, actions, beta):
        return F.smooth_l1_loss(self.predict(memory, mask), actions, beta=beta)

    def sample(self, memory, mask, generator):
        return self.predict(memory, mask)


def _time_embedding(t: torch.Tensor, dim: int) -> torch.Tensor:
    """Sinusoidal embedding of t in [0, 1] (B,) -> (B, dim)."""
    half = dim // 2
    freqs = torch.exp(-math.log(10000.0) * torch.arange(half, device=t.device) / half)
    args = t[:, None] * 1000.0 * freqs[None]
    return torch.cat([args.sin(), args.cos()], dim=-1)


class _Denoiser(nn.Module):
    """Noisy chunk (B, K, 4) + time (B,) + memory -> (B, K, 4)."""

    def __init__(self, config: HeadConfig) -> None:
        super().__init__()
        self.config = config
        self.inp = nn.Linear(config.action_dim, config.d_model)
        self.pos = nn.Parameter(torch.randn(config.chunk, config.d_model) * 0.02)
        self.time = nn.Sequential(
            nn.Linear(config.d_model, config.d_model), nn.GELU(), nn.Linear(config.d_model, config.d_model)
        )
        self.decoder = _decoder(config)
        self.out = nn.Linear(config.d_model, config.action_dim)

    def forward(self, x: torch.Tensor, t: torch.Tensor, mem: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        h = self.inp(x) + self.pos + self.time(_time_embedding(t, self.config.d_model)).unsqueeze(1)
        return self.out(self.decoder(h, mem, memory_key_padding_mask=~mask))


def cosine_alphas_cumprod(steps: int, s: float = 0.008) -> torch.Tensor:
    """squaredcos_cap_v2 (Nichol & Dhariwal): betas capped at 0.999; returns alpha_bar (steps,)."""
    t = torch.arange(steps + 1, dtype=torch.float64) / steps
    f = torch.cos((t + s) / (1 + s) * math.pi / 2) ** 2
    betas = torch.clamp(1 - f[1:] / f[:-1], max=0.999)
    return torch.cumprod(1 - betas, dim=0).float()


class DiffusionHead(ActionHead):
    def __init__(self, config: HeadConfig, memory_dim: int) -> None:
        super().__init__(config, memory_dim)
        self.denoiser = _Denoiser(config)
        self.register_buffer("alpha_bar", cosine_alphas_cumprod(config.diffusion_steps), persistent=False)

    def loss(self, memory, mask, actions, beta):
        mem = self.memory_proj(memory)
        b = actions.shape[0]
        steps = torch.randint(0, self.config.diffusion_steps, (b,), device=actions.device)
        noise = torch.randn_like(actions)
        ab = self.alpha_bar[steps].view(b, 1, 1)
        noisy = ab.sqrt() * actions + (1 - ab).sqrt() * noise
        pred = self.denoiser(noisy, steps.float() / self.config.diffusion_steps, mem, mask)
        return F.mse_loss(pred, noise)

    def sample(self, memory, mask, generator):
        """Deterministic DDIM (eta = 0) from seeded noise."""
        mem = self.memory_proj(memory)
        b, c = memory.shape[0], self.config
        x = torch.randn((b, c.chunk, c.action_dim), generator=generator, device=memory.device, dtype=mem.dtype)
        timesteps = torch.linspace(c.diffusion_steps - 1, 0, c.inference_steps).round().long()
        for i, t in enumerate(timesteps):
            ab = self.alpha_bar[t]
            ab_prev = self.alpha_bar[timesteps[i + 1]] if i + 1 < len(timesteps) else torch.tensor(1.0)
            eps = self.denoiser(x, torch.full((b,), float(t) / c.diffusion_steps, device=x.device), mem, mask)
            # x0 clipped, and eps made consistent with it (diffusers' clip_sample): at the first, noisiest steps
            # alpha_bar is ~1e-5 and an unclipped x0 amplifies the denoiser's error ~300x
            x0 = ((x - (1 - ab).sqrt() * eps) / ab.sqrt()).clamp(-c.clip_sample, c.clip_sample)
            eps = (x - ab.sqrt() * x0) / (1 - ab).sqrt()
            x = ab_prev.sqrt() * x0 + (1 - ab_prev).sqrt() * eps
        return x


class FlowHead(ActionHead):
    def __init__(self, config: HeadConfig, memory_dim: int) -> None:
        super().__init__(config, memory_dim)
        self.velocity = _Denoiser(config)
        self._beta = torch.distributions.Beta(torch.tensor(1.5), torch.tensor(1.0))

    def loss(self, memory, mask, actions, beta):
        mem = self.memory_proj(memory)
        t = self._beta.sample((actions.shape[0],)).to(actions.device)
        noise = torch.randn_like(actions)
        x_t = t.view(-1, 1, 1) * noise + (1 - t.view(-1, 1, 1)) * actions
        return F.mse_loss(self.velocity(x_t, t, mem, mask), noise - actions)

    def sample(self, memory, mask, generator):
        mem = self.memory_proj(memory)
        b, c = memory.shape[0], self.config
        x = torch.randn((b, c.chunk, c.action_dim), generator=generator, device=memory.device, dtype=mem.dtype)
        dt = 1.0 / c.inference_steps
        for i in range(c.inference_steps):
            t = torch.full((b,), 1.0 - i * dt, device=x.device)
            x = x - dt * self.velocity(x, t, mem, mask)
        return x


HEAD_CLASSES: dict[str, type[ActionHead]] = {
    "act": ACTHead,
    "mlp": MLPHead,
    "diffusion": DiffusionHead,
    "flow": FlowHead,
}


def build_head(config: HeadConfig, memory_dim: int) -> ActionHead:
    return HEAD_CLASSES[config.kind](config, memory_dim)
