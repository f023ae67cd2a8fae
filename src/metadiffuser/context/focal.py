"""FOCAL's task encoder (Li et al., ICLR 2021): single transitions, distance metric learning.

The encoder embeds each transition (s, a, r, s') with a deterministic MLP; a task's z is the mean
of its context transitions' embeddings. It learns apart from any value loss, by distance metric
learning (DML) on pairs of contexts: contexts of the same task are pulled together by their
squared distance, contexts of different tasks pushed apart by an inverse power of their distance,

    L = mean_{same task} ||z_i - z_j||^2 + mean_{different tasks} beta / (||z_i - z_j||^n + eps),

so that, unlike a contrastive softmax, every pair of tasks is kept apart on its own and the
negative term is bounded (eps) when two tasks' embeddings coincide.

The encoder keeps `ContextEncoder`'s interface (windows [B, N, h, D] -> z [B, z_dim]): the N x h
transitions of the windows are the context, so it also serves as `--context.encoder focal`.
"""

from __future__ import annotations

import torch
from torch import nn

from metadiffuser.nn.mlp import MLP


class FocalEncoder(nn.Module):
    """Per-transition embedding, mean over every transition of every window."""

    def __init__(self, transition_dim: int, h: int, z_dim: int = 64, hidden: int = 128):
        super().__init__()
        self.transition_dim, self.h, self.z_dim = transition_dim, h, z_dim
        self.net = MLP(transition_dim, z_dim, hidden=hidden, layers=3)

    def forward(self, windows: torch.Tensor) -> torch.Tensor:
        if windows.dim() != 4 or windows.shape[2:] != (self.h, self.transition_dim):
            raise ValueError(f"context encoder expects windows [B, N, {self.h}, {self.transition_dim}], got {tuple(windows.shape)}")
        return self.net(windows.reshape(windows.shape[0], -1, self.transition_dim)).mean(1)


def distance_metric_loss(z: torch.Tensor, tasks: torch.Tensor, beta: float = 1.0, power: float = 2.0, eps: float = 0.1) -> dict[str, torch.Tensor]:
    """FOCAL's DML over all pairs i < j of the contexts z [B, z_dim] of tasks [B].

    Returns the positive term (mean squared distance of same-task pairs), the negative term (mean
    beta / (d^power + eps) of different-task pairs) and their sum; a term with no pairs is 0.
    """
    if z.dim() != 2 or tasks.shape != z.shape[:1]:
        raise ValueError(f"distance_metric_loss expects z [B, z_dim] and tasks [B], got {tuple(z.shape)} and {tuple(tasks.shape)}")
    i, j = torch.triu_indices(len(z), len(z), offset=1, device=z.device)
    sq = (z[i] - z[j]).pow(2).sum(-1)
    same = tasks[i] == tasks[j]
    zero = z.new_zeros(())
    pos = sq[same].mean() if same.any() else zero
    # d^power from the squared distance; the + 1e-12 keeps the gradient of sqrt finite at d = 0
    d_pow = (sq + 1e-12).pow(power / 2)
    neg = (beta / (d_pow[~same] + eps)).mean() if (~same).any() else zero
    return {"dml_pos": pos, "dml_neg": neg, "dml": pos + neg}
