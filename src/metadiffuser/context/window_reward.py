"""The appendix-H reward model: the first (down-sampling) half of the temporal U-Net over a plan
window, with the context embedding added in every residual block, and a final linear layer to
a scalar, the window's return J(x, z).

The library's default R is a per-transition MLP (J = sum_t R(s_t, a_t, z)); this module exists
to measure that choice against the paper's (`bench/reward_arch.py`).
"""

from __future__ import annotations

from typing import cast

import torch
from torch import nn

from metadiffuser.nn.temporal_unet import ResidualTemporalBlock


class WindowReturnModel(nn.Module):
    def __init__(self, horizon: int, transition_dim: int, z_dim: int, dim: int = 32, dim_mults: tuple[int, ...] = (1, 2), embed_dim: int = 64):
        super().__init__()
        if horizon % (2 ** (len(dim_mults) - 1)):
            raise ValueError(f"horizon {horizon} must be divisible by 2^(levels-1) for dim_mults={dim_mults}")
        self.horizon, self.transition_dim = horizon, transition_dim
        self.context_mlp = nn.Sequential(nn.Linear(z_dim, 256), nn.Mish(), nn.Linear(256, embed_dim))
        dims = [transition_dim] + [dim * m for m in dim_mults]
        self.blocks = nn.ModuleList()
        length = horizon
        for i, (cin, cout) in enumerate(zip(dims[:-1], dims[1:])):
            last = i == len(dim_mults) - 1
            self.blocks.append(
                nn.ModuleList(
                    [
                        ResidualTemporalBlock(cin, cout, embed_dim),
                        ResidualTemporalBlock(cout, cout, embed_dim),
                        nn.Conv1d(cout, cout, 3, stride=2, padding=1) if not last else nn.Identity(),
                    ]
                )
            )
            length = length if last else length // 2
        self.out = nn.Linear(dims[-1] * length, 1)

    def forward(self, x: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """x[B, H, D] normalised plan, z[B, z_dim] -> J[B] (sum of normalised rewards)."""
        emb = self.context_mlp(z)
        h = x.transpose(1, 2)
        for res1, res2, down in cast("list[tuple[nn.Module, nn.Module, nn.Module]]", self.blocks):
            h = down(res2(res1(h, emb), emb))
        return self.out(h.flatten(1)).squeeze(-1)
