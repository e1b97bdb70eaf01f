"""The transformer diffusion head: noisy action tokens attend to the observation tokens and a
diffusion-timestep token (Time-series Diffusion Transformer, as in Diffusion Policy), with causal
self-attention over the action sequence; it predicts the noise (epsilon)."""

from __future__ import annotations

import math

import torch
from torch import nn

from .config import FMTConfig

__all__ = ["SinusoidalEmbedding", "DiffusionHead"]


class SinusoidalEmbedding(nn.Module):
    """(B,) diffusion steps -> (B, d) sinusoids of geometrically spaced frequencies."""

    def __init__(self, d: int):
        super().__init__()
        self.d = d

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        half = self.d // 2
        freqs = torch.exp(-math.log(10_000) * torch.arange(half, device=t.device, dtype=torch.float32) / max(half - 1, 1))
        angles = t.float()[:, None] * freqs[None]
        return torch.cat([angles.sin(), angles.cos()], dim=-1)


class DiffusionHead(nn.Module):
    def __init__(self, config: FMTConfig):
        super().__init__()
        d = config.d_model
        self.action_in = nn.Linear(config.action_dim, d)
        self.position = nn.Parameter(torch.randn(1, config.horizon, d) * 0.02)
        self.time = nn.Sequential(SinusoidalEmbedding(d), nn.Linear(d, 4 * d), nn.Mish(), nn.Linear(4 * d, d))
        layer = nn.TransformerDecoderLayer(d, config.decoder_heads, 4 * d, config.dropout, activation="gelu",
                                           batch_first=True, norm_first=True)
        self.decoder = nn.TransformerDecoder(layer, config.decoder_layers)
        self.norm = nn.LayerNorm(d)
        self.out = nn.Linear(d, config.action_dim)
        causal = torch.triu(torch.full((config.horizon, config.horizon), float("-inf")), diagonal=1)
        self.register_buffer("causal_mask", causal, persistent=False)

    def forward(self, noisy_actions: torch.Tensor, timesteps: torch.Tensor, observation: torch.Tensor) -> torch.Tensor:
        """noisy_actions (B, H, 10), timesteps (B,), observation (B, N, d) -> predicted noise (B, H, 10)."""
        x = self.action_in(noisy_actions) + self.position
        memory = torch.cat([self.time(timesteps)[:, None], observation], dim=1)
        x = self.decoder(x, memory, tgt_mask=self.causal_mask, tgt_is_causal=True)
        return self.out(self.norm(x))
