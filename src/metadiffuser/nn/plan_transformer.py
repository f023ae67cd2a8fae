"""A transformer noise model over the plan's time steps: an alternative to the temporal U-Net.

Each of the H rows [s_t, a_t] is one token (a linear projection plus a learned position embedding);
blocks of self-attention and an MLP are conditioned on the diffusion step and the context through
adaptive layer norm with zero-initialised gates (DiT's adaLN-Zero: Peebles and Xie, 2023), so every
block starts as the identity and the untrained model predicts zeros. The step and context are
embedded as in the U-Net, and the unconditional branch of classifier-free guidance zeroes the
context embedding (`context_mask`) the same way. Why offer it: on CPU a transformer's work is large
matrix products rather than the U-Net's small convolutions, and a recent study of diffusion planners
found transformers ahead of U-Nets; whether it pays per core-hour here is measured in docs/results/training-cost.md.
"""

from __future__ import annotations

import torch
from torch import nn

from metadiffuser.nn.conditioning import ConditionedNoiseModel


def zero_linear(cin: int, cout: int) -> nn.Linear:
    """A linear layer that starts at zero (adaLN-Zero's gates and output)."""
    layer = nn.Linear(cin, cout)
    nn.init.zeros_(layer.weight)
    nn.init.zeros_(layer.bias)
    return layer


class AdaLNBlock(nn.Module):
    """Pre-norm self-attention and MLP, each shifted, scaled and gated by the condition."""

    def __init__(self, width: int, heads: int, cond_dim: int, mlp_ratio: int = 4):
        super().__init__()
        if width % heads:
            raise ValueError(f"transformer width {width} must be divisible by its {heads} heads")
        self.norm1 = nn.LayerNorm(width, elementwise_affine=False)
        self.attn = nn.MultiheadAttention(width, heads, batch_first=True)
        self.norm2 = nn.LayerNorm(width, elementwise_affine=False)
        self.mlp = nn.Sequential(nn.Linear(width, mlp_ratio * width), nn.GELU(approximate="tanh"), nn.Linear(mlp_ratio * width, width))
        self.modulation = nn.Sequential(nn.Mish(), zero_linear(cond_dim, 6 * width))

    def forward(self, h: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        shift1, scale1, gate1, shift2, scale2, gate2 = self.modulation(cond)[:, None].chunk(6, dim=-1)
        x = self.norm1(h) * (1 + scale1) + shift1
        h = h + gate1 * self.attn(x, x, x, need_weights=False)[0]
        x = self.norm2(h) * (1 + scale2) + shift2
        return h + gate2 * self.mlp(x)


class PlanTransformer(ConditionedNoiseModel):
    """eps_theta(x_k, k, z) or x0_theta(x_k, k, z) over H tokens; output has the shape of x (the NoiseModel protocol)."""

    def __init__(
        self,
        horizon: int,
        transition_dim: int,
        context_dim: int = 64,
        width: int = 128,
        depth: int = 4,
        heads: int = 4,
        embed_dim: int = 64,
        embed_hidden: int = 256,
    ):
        super().__init__(horizon, transition_dim, context_dim, embed_dim, embed_hidden)
        cond_dim = self.cond_dim
        self.embed = nn.Linear(transition_dim, width)
        self.position = nn.Parameter(torch.zeros(1, horizon, width))
        nn.init.normal_(self.position, std=0.02)
        self.blocks = nn.ModuleList([AdaLNBlock(width, heads, cond_dim) for _ in range(depth)])
        self.final_norm = nn.LayerNorm(width, elementwise_affine=False)
        self.final_modulation = nn.Sequential(nn.Mish(), zero_linear(cond_dim, 2 * width))
        self.out = zero_linear(width, transition_dim)

    def forward(self, x: torch.Tensor, k: torch.Tensor, z: torch.Tensor | None = None, context_mask: torch.Tensor | None = None) -> torch.Tensor:
        """x[B, H, D], k[B], z[B, E] or None (unconditional), context_mask[B] (1 keep, 0 drop)."""
        cond = self.condition(x, k, z, context_mask)
        h = self.embed(x) + self.position
        for block in self.blocks:
            h = block(h, cond)
        shift, scale = self.final_modulation(cond)[:, None].chunk(2, dim=-1)
        return self.out(self.final_norm(h) * (1 + scale) + shift)
