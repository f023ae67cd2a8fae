"""What every noise model shares: the embedding of the diffusion step and the task context, and the
checks on its inputs (the NoiseModel protocol's shapes).

The step (sinusoidal features) and the context are each embedded by a 2-layer MLP (Mish) and
concatenated; the unconditional branch of classifier-free guidance zeroes the context part, for
z = None or per row where `context_mask` is 0, as in the paper's pseudocode. A network subclasses
`ConditionedNoiseModel` and spends `cond_dim` features of condition however its blocks need them.
"""

from __future__ import annotations

import math

import torch
from torch import nn


class SinusoidalEmbedding(nn.Module):
    def __init__(self, dim: int):
        super().__init__()
        if dim % 2:
            raise ValueError(f"sinusoidal embedding needs an even dim, got {dim}")
        self.dim = dim

    def forward(self, k: torch.Tensor) -> torch.Tensor:
        half = self.dim // 2
        freqs = torch.exp(-math.log(10000.0) * torch.arange(half, device=k.device, dtype=torch.float32) / max(half - 1, 1))
        args = k.float()[:, None] * freqs[None]
        return torch.cat([args.sin(), args.cos()], dim=-1)


class ConditionedNoiseModel(nn.Module):
    """The NoiseModel protocol's attributes, the step and context embeddings (registered first, as
    `time_mlp` and `context_mlp`) and the input checks; subclasses build their blocks after."""

    def __init__(self, horizon: int, transition_dim: int, context_dim: int, embed_dim: int, embed_hidden: int):
        super().__init__()
        self.horizon, self.transition_dim, self.context_dim = horizon, transition_dim, context_dim
        self.time_mlp = nn.Sequential(SinusoidalEmbedding(embed_dim), nn.Linear(embed_dim, embed_hidden), nn.Mish(), nn.Linear(embed_hidden, embed_dim))
        self.context_mlp = nn.Sequential(nn.Linear(context_dim, embed_hidden), nn.Mish(), nn.Linear(embed_hidden, embed_dim))
        self.cond_dim = 2 * embed_dim

    def condition(self, x: torch.Tensor, k: torch.Tensor, z: torch.Tensor | None, context_mask: torch.Tensor | None) -> torch.Tensor:
        """[B, cond_dim]: [step embedding, context embedding] per row, after checking x's shape (and z's)."""
        if x.dim() != 3 or x.shape[1:] != (self.horizon, self.transition_dim):
            raise ValueError(f"noise model expects x of shape [B, {self.horizon}, {self.transition_dim}], got {tuple(x.shape)}")
        B = x.shape[0]
        t_emb = self.time_mlp(k.reshape(B))
        if z is None:
            return torch.cat([t_emb, torch.zeros_like(t_emb)], dim=-1)
        if z.shape != (B, self.context_dim):
            raise ValueError(f"context must have shape [{B}, {self.context_dim}], got {tuple(z.shape)}")
        c_emb = self.context_mlp(z)
        if context_mask is not None:
            c_emb = c_emb * context_mask.reshape(B, 1).to(c_emb.dtype)
        return torch.cat([t_emb, c_emb], dim=-1)
