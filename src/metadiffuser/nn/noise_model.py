"""The interface every noise model of the planner implements (the temporal U-Net is one).

    forward(x[B, H, D], k[B], z[B, context_dim] | None, context_mask[B] | None) -> [B, H, D]

x is a noisy plan of H rows [s_t, a_t] (D = obs_dim + act_dim, normalised), k the integer
diffusion step, z the task context; z = None (or context_mask = 0 for a row) is the learned
unconditional branch of classifier-free guidance. The output is the predicted noise (or x0, per
the diffusion's `predict_epsilon`), of x's shape. Swap in another network by implementing this
and building it in `diffusion.train.build_noise_model`'s place (docs/architecture.md, "swap the noise model").
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Protocol

import torch


class NoiseModel(Protocol):
    horizon: int  # H, the plan length it was built for
    transition_dim: int  # D
    context_dim: int  # the size of z

    def __call__(self, x: torch.Tensor, k: torch.Tensor, z: torch.Tensor | None = None, context_mask: torch.Tensor | None = None) -> torch.Tensor: ...

    def parameters(self, recurse: bool = True) -> Iterator[torch.nn.Parameter]: ...
