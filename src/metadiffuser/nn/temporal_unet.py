"""Temporal U-Net noise model (Diffuser's block structure; MetaDiffuser appendix H).

Input x[B, H, D] (rows = time steps), diffusion step k[B] and an optional context z[B, E].
The step and the context are each embedded by a 2-layer MLP (256 hidden, Mish) into 64-d
vectors that are concatenated and added after the first convolution of every residual
block. The unconditional branch of classifier-free guidance multiplies the context
embedding by zero (`context_mask`), as in the paper's pseudocode.
"""

from __future__ import annotations

import math
from typing import cast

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


def condition_mlps(context_dim: int, embed_dim: int, embed_hidden: int) -> tuple[nn.Sequential, nn.Sequential]:
    """The diffusion step's and the context's embeddings (2-layer MLPs, Mish), shared by every noise model."""
    time_mlp = nn.Sequential(SinusoidalEmbedding(embed_dim), nn.Linear(embed_dim, embed_hidden), nn.Mish(), nn.Linear(embed_hidden, embed_dim))
    context_mlp = nn.Sequential(nn.Linear(context_dim, embed_hidden), nn.Mish(), nn.Linear(embed_hidden, embed_dim))
    return time_mlp, context_mlp


def condition_embedding(
    time_mlp: nn.Module, context_mlp: nn.Module, context_dim: int, k: torch.Tensor, z: torch.Tensor | None, context_mask: torch.Tensor | None
) -> torch.Tensor:
    """[step embedding, context embedding] per row; the context part is zero where z is None or the
    row's context_mask is 0 (the unconditional branch of classifier-free guidance)."""
    B = k.reshape(-1).shape[0]
    t_emb = time_mlp(k.reshape(B))
    if z is None:
        c_emb = torch.zeros(B, t_emb.shape[1], device=t_emb.device, dtype=t_emb.dtype)
    else:
        if z.shape != (B, context_dim):
            raise ValueError(f"context must have shape [{B}, {context_dim}], got {tuple(z.shape)}")
        c_emb = context_mlp(z)
        if context_mask is not None:
            c_emb = c_emb * context_mask.reshape(B, 1).to(c_emb.dtype)
    return torch.cat([t_emb, c_emb], dim=-1)


class Conv1dBlock(nn.Module):
    """Conv1d -> GroupNorm -> Mish."""

    def __init__(self, cin: int, cout: int, kernel: int, groups: int = 8):
        super().__init__()
        self.block = nn.Sequential(nn.Conv1d(cin, cout, kernel, padding=kernel // 2), nn.GroupNorm(groups, cout), nn.Mish())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.block(x)


class ResidualTemporalBlock(nn.Module):
    def __init__(self, cin: int, cout: int, embed_dim: int, kernel: int = 5):
        super().__init__()
        self.blocks = nn.ModuleList([Conv1dBlock(cin, cout, kernel), Conv1dBlock(cout, cout, kernel)])
        self.embed = nn.Sequential(nn.Mish(), nn.Linear(embed_dim, cout))
        self.residual = nn.Conv1d(cin, cout, 1) if cin != cout else nn.Identity()

    def forward(self, x: torch.Tensor, emb: torch.Tensor) -> torch.Tensor:
        out = self.blocks[0](x) + self.embed(emb)[:, :, None]
        out = self.blocks[1](out)
        return out + self.residual(x)


class TemporalUnet(nn.Module):
    """eps_theta(x_k, k, z) or x0_theta(x_k, k, z); output has the shape of x."""

    def __init__(
        self,
        horizon: int,
        transition_dim: int,
        context_dim: int = 64,
        dim: int = 32,
        dim_mults: tuple[int, ...] = (1, 2, 4),
        kernel: int = 5,
        embed_dim: int = 64,
        embed_hidden: int = 256,
    ):
        super().__init__()
        levels = len(dim_mults)
        if horizon % (2 ** (levels - 1)):
            raise ValueError(f"horizon {horizon} must be divisible by 2^(levels-1) = {2 ** (levels - 1)} for dim_mults={dim_mults}")
        self.horizon, self.transition_dim, self.context_dim = horizon, transition_dim, context_dim
        dims = [transition_dim] + [dim * m for m in dim_mults]
        self.time_mlp, self.context_mlp = condition_mlps(context_dim, embed_dim, embed_hidden)
        cond_dim = 2 * embed_dim
        self.downs = nn.ModuleList()
        for i, (cin, cout) in enumerate(zip(dims[:-1], dims[1:])):
            last = i == levels - 1
            self.downs.append(
                nn.ModuleList(
                    [
                        ResidualTemporalBlock(cin, cout, cond_dim, kernel),
                        ResidualTemporalBlock(cout, cout, cond_dim, kernel),
                        nn.Conv1d(cout, cout, 3, stride=2, padding=1) if not last else nn.Identity(),
                    ]
                )
            )
        mid = dims[-1]
        self.mid1 = ResidualTemporalBlock(mid, mid, cond_dim, kernel)
        self.mid2 = ResidualTemporalBlock(mid, mid, cond_dim, kernel)
        self.ups = nn.ModuleList()
        for cin, cout in reversed(list(zip(dims[1:-1], dims[2:]))):
            self.ups.append(
                nn.ModuleList(
                    [
                        ResidualTemporalBlock(cout * 2, cin, cond_dim, kernel),
                        ResidualTemporalBlock(cin, cin, cond_dim, kernel),
                        nn.ConvTranspose1d(cin, cin, 4, stride=2, padding=1),
                    ]
                )
            )
        self.final = nn.Sequential(Conv1dBlock(dims[1], dims[1], kernel), nn.Conv1d(dims[1], transition_dim, 1))

    def forward(self, x: torch.Tensor, k: torch.Tensor, z: torch.Tensor | None = None, context_mask: torch.Tensor | None = None) -> torch.Tensor:
        """x[B, H, D], k[B], z[B, E] or None (unconditional), context_mask[B] (1 keep, 0 drop)."""
        if x.dim() != 3 or x.shape[1:] != (self.horizon, self.transition_dim):
            raise ValueError(f"noise model expects x of shape [B, {self.horizon}, {self.transition_dim}], got {tuple(x.shape)}")
        emb = condition_embedding(self.time_mlp, self.context_mlp, self.context_dim, k.reshape(x.shape[0]), z, context_mask)
        h = x.transpose(1, 2)
        skips = []
        for res1, res2, down in cast("list[tuple[nn.Module, nn.Module, nn.Module]]", self.downs):
            h = res2(res1(h, emb), emb)
            skips.append(h)
            h = down(h)
        h = self.mid2(self.mid1(h, emb), emb)
        for res1, res2, up in cast("list[tuple[nn.Module, nn.Module, nn.Module]]", self.ups):
            h = torch.cat([h, skips.pop()], dim=1)
            h = up(res2(res1(h, emb), emb))
        return self.final(h).transpose(1, 2)
