"""Temporal U-Net noise model (Diffuser's block structure; MetaDiffuser appendix H).

Input x[B, H, D] (rows = time steps), diffusion step k[B] and an optional context z[B, E].
The step and the context are each embedded by a 2-layer MLP (256 hidden, Mish) into 64-d
vectors that are concatenated and added after the first convolution of every residual
block. The unconditional branch of classifier-free guidance multiplies the context
embedding by zero (`context_mask`), as in the paper's pseudocode.
"""

from __future__ import annotations

from typing import cast

import torch
from torch import nn

from metadiffuser.nn.conditioning import ConditionedNoiseModel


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


class TemporalUnet(ConditionedNoiseModel):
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
        levels = len(dim_mults)
        if horizon % (2 ** (levels - 1)):
            raise ValueError(f"horizon {horizon} must be divisible by 2^(levels-1) = {2 ** (levels - 1)} for dim_mults={dim_mults}")
        super().__init__(horizon, transition_dim, context_dim, embed_dim, embed_hidden)
        dims = [transition_dim] + [dim * m for m in dim_mults]
        cond_dim = self.cond_dim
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
        emb = self.condition(x, k, z, context_mask)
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
