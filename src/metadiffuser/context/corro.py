"""A CORRO-style contrastive context encoder (Yuan & Lu 2022), for Ours+CORRO (paper Table 3).

CORRO embeds single transitions (s, a, r, s') and learns by InfoNCE: an anchor transition's
positive is another transition of the same task, its negatives are the *same* (s, a) relabelled
with the reward and next state it would have had in other tasks. Sharing (s, a) with the anchor,
the negatives can only be told apart by the task's reward and dynamics, so the encoder cannot
lean on which states the behaviour policy visited (CORRO's point). The relabelling comes from a
learned model M(s, a, task) -> (r, s') over the training tasks (CORRO's generative option; its
other option, reward randomisation, cannot relabel dynamics).

The encoder keeps the interface of `ContextEncoder` (windows [B, N, h, D] -> z [B, z_dim]): a
task's z is an attention-weighted mean of its transitions' embeddings, L2-normalised.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from metadiffuser.nn.mlp import MLP


class CorroEncoder(nn.Module):
    """Per-transition embedding + attention pooling over every transition of every window."""

    def __init__(self, transition_dim: int, h: int, z_dim: int = 64, hidden: int = 128):
        super().__init__()
        self.transition_dim, self.h, self.z_dim = transition_dim, h, z_dim
        self.net = MLP(transition_dim, z_dim, hidden=hidden, layers=3)
        self.score = nn.Linear(z_dim, 1)

    def embed(self, transitions: torch.Tensor) -> torch.Tensor:
        """[..., D] -> unit vectors [..., z_dim]: the space InfoNCE compares in."""
        return F.normalize(self.net(transitions), dim=-1)

    def forward(self, windows: torch.Tensor) -> torch.Tensor:
        if windows.dim() != 4 or windows.shape[2:] != (self.h, self.transition_dim):
            raise ValueError(f"context encoder expects windows [B, N, {self.h}, {self.transition_dim}], got {tuple(windows.shape)}")
        e = self.embed(windows.reshape(windows.shape[0], -1, self.transition_dim))  # [B, N*h, z]
        w = torch.softmax(self.score(e), dim=1)
        return F.normalize((w * e).sum(1), dim=-1)


class RelabelModel(nn.Module):
    """M(s, a, task) -> (r, s'): what a transition's (s, a) would give in another training task."""

    def __init__(self, obs_dim: int, act_dim: int, n_tasks: int, hidden: int = 256, task_dim: int = 32):
        super().__init__()
        self.obs_dim, self.act_dim = obs_dim, act_dim
        self.task = nn.Embedding(n_tasks, task_dim)
        self.net = MLP(obs_dim + act_dim + task_dim, 1 + obs_dim, hidden=hidden, layers=3)

    def forward(self, s: torch.Tensor, a: torch.Tensor, task: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        out = self.net(torch.cat([s, a, self.task(task)], -1))
        return out[..., 0], s + out[..., 1:]

    def loss(self, s, a, r, s_next, task) -> torch.Tensor:
        r_hat, s_hat = self(s, a, task)
        return (r_hat - r).pow(2).mean() + (s_hat - s_next).pow(2).mean()


def other_tasks(tasks: torch.Tensor, n_tasks: int, n: int, generator: torch.Generator) -> torch.Tensor:
    """[B, n] task indices drawn uniformly from the tasks other than each row's own."""
    if n_tasks < 2:
        raise ValueError("CORRO's negatives need at least 2 training tasks")
    shift = torch.randint(1, n_tasks, (len(tasks), n), generator=generator)
    return (tasks[:, None] + shift.to(tasks.device)) % n_tasks


def info_nce(anchor: torch.Tensor, positive: torch.Tensor, negatives: torch.Tensor, temperature: float) -> torch.Tensor:
    """anchor, positive [B, z] and negatives [B, n, z], all unit vectors; the positive is class 0."""
    logits = torch.cat([(anchor * positive).sum(-1, keepdim=True), torch.einsum("bz,bnz->bn", anchor, negatives)], -1) / temperature
    return F.cross_entropy(logits, torch.zeros(len(anchor), dtype=torch.long, device=anchor.device))


def corro_losses(
    encoder: CorroEncoder,
    relabel: RelabelModel,
    tasks: torch.Tensor,
    tr: torch.Tensor,
    n_tasks: int,
    n_negatives: int,
    temperature: float,
    generator: torch.Generator,
) -> dict[str, torch.Tensor]:
    """tr [B, M >= 2, D] normalised transitions of task tasks[b]; transition 0 is the anchor,
    1 its positive. The relabelling model learns from all M; the negatives it makes are
    detached so the contrastive loss never trains it to make them easy."""
    o, a_dim = relabel.obs_dim, relabel.act_dim
    s, a, r, s2 = tr[..., :o], tr[..., o : o + a_dim], tr[..., o + a_dim], tr[..., o + a_dim + 1 :]
    relabel_loss = relabel.loss(s, a, r, s2, tasks[:, None].expand(-1, tr.shape[1]))
    others = other_tasks(tasks, n_tasks, n_negatives, generator)
    s0, a0 = s[:, :1].expand(-1, n_negatives, -1), a[:, :1].expand(-1, n_negatives, -1)
    with torch.no_grad():
        r_neg, s2_neg = relabel(s0, a0, others)
    negatives = torch.cat([s0, a0, r_neg[..., None], s2_neg], -1)
    nce = info_nce(encoder.embed(tr[:, 0]), encoder.embed(tr[:, 1]), encoder.embed(negatives), temperature)
    return {"nce": nce, "relabel": relabel_loss}
