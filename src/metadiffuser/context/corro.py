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

    def loss(self, s: torch.Tensor, a: torch.Tensor, r: torch.Tensor, s_next: torch.Tensor, task: torch.Tensor) -> torch.Tensor:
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
    relabel: RelabelModel | PooledCVAE,
    tasks: torch.Tensor,
    tr: torch.Tensor,
    n_tasks: int,
    n_negatives: int,
    temperature: float,
    generator: torch.Generator,
    anchor: str = "real",
    set_size: int = 1,
    negatives_of: str = "anchor",
    hidden_columns: torch.Tensor | None = None,
) -> dict[str, torch.Tensor]:
    """tr [B, M >= 2 set_size, D] normalised transitions of task tasks[b]. The anchor is the first
    `set_size` of them, the positive the next `set_size` (CORRO: one each; with more, their
    embeddings are averaged, as a context's are). The negatives are the anchor's (s, a) with the
    (r, s') the relabeller gives under other tasks (or a prior sample, one per set). With
    anchor = "pooled" the anchor's and positive's (s, a) are another batch row's, relabelled under
    the row's task: the reward's level then cannot tell the anchor from its negatives. With
    negatives_of = "positive" the negatives relabel the positive's (s, a) instead, so the positive and
    its negatives differ in (r, s') alone and nothing is won by ignoring the task. The
    relabeller learns from all M; what it makes is detached, so the contrastive loss never trains
    it to make negatives easy. `hidden_columns` (ContextModel.hidden_columns) are zeroed in every row
    the encoder embeds, as in the windows it encodes later; the relabeller still sees them."""
    m = set_size
    if tr.shape[1] < 2 * m:
        raise ValueError(f"CORRO with sets of {m} transitions needs at least {2 * m} per task in a batch (context.targets_per_task), got {tr.shape[1]}")
    o, a_dim = relabel.obs_dim, relabel.act_dim
    s, a, r, s2 = tr[..., :o], tr[..., o : o + a_dim], tr[..., o + a_dim], tr[..., o + a_dim + 1 :]
    if isinstance(relabel, RelabelModel):
        relabel_loss = relabel.loss(s, a, r, s2, tasks[:, None].expand(-1, tr.shape[1]))
    else:
        relabel_loss = relabel.loss(s, a, r, s2, generator)
    q, k = tr[:, :m], tr[:, m : 2 * m]
    if anchor == "pooled":
        if not isinstance(relabel, RelabelModel):
            raise ValueError("CORRO's pooled anchors are relabelled under their task: they need the task-model relabeller (context.corro_relabel task-model)")
        src = torch.randperm(len(tr), generator=generator).to(tr.device)
        with torch.no_grad():
            q, k = (_relabelled(relabel, x[src], tasks[:, None].expand(-1, m)) for x in (q, k))
    elif anchor != "real":
        raise ValueError(f"unknown CORRO anchor {anchor!r}; choose real or pooled")
    if negatives_of not in ("anchor", "positive"):
        raise ValueError(f"unknown CORRO negatives_of {negatives_of!r}; choose anchor or positive")
    base = k if negatives_of == "positive" else q
    others = other_tasks(tasks, n_tasks, n_negatives, generator)
    s0, a0 = base[:, None, :, :o].expand(-1, n_negatives, -1, -1), base[:, None, :, o : o + a_dim].expand(-1, n_negatives, -1, -1)
    with torch.no_grad():
        if isinstance(relabel, RelabelModel):
            r_neg, s2_neg = relabel(s0, a0, others[..., None].expand(-1, -1, m))
        else:
            r_neg, s2_neg = relabel.sample(s0, a0, generator, per_set=True)
    negatives = torch.cat([s0, a0, r_neg[..., None], s2_neg], -1)  # [B, n, m, D]
    if hidden_columns is not None and len(hidden_columns):
        q, k, negatives = (x.index_fill(-1, hidden_columns, 0.0) for x in (q, k, negatives))
    if m == 1:  # CORRO's single transitions (kept free of a re-normalisation, so its runs reproduce)
        nce = info_nce(encoder.embed(q[:, 0]), encoder.embed(k[:, 0]), encoder.embed(negatives[:, :, 0]), temperature)
    else:
        q_z, k_z, neg_z = (F.normalize(encoder.embed(x).mean(-2), dim=-1) for x in (q, k, negatives))
        nce = info_nce(q_z, k_z, neg_z, temperature)
    return {"nce": nce, "relabel": relabel_loss}


def _relabelled(relabel: RelabelModel, tr: torch.Tensor, tasks: torch.Tensor) -> torch.Tensor:
    """Rows tr [..., D] with their (r, s') replaced by the relabeller's under `tasks` [...]."""
    o, a_dim = relabel.obs_dim, relabel.act_dim
    s, a = tr[..., :o], tr[..., o : o + a_dim]
    r, s2 = relabel(s, a, tasks)
    return torch.cat([s, a, r[..., None], s2], -1)


class PooledCVAE(nn.Module):
    """CORRO's default negative generator: a conditional VAE of (r, s') given (s, a), fit on the
    pooled transitions of all training tasks and frozen. Which task a transition came from is
    not an input, so its latent has to carry it; sampled from the prior N(0, I), the decoder
    gives what (s, a) leads to under *some* training task (CORRO: hidden 64, one layer, latent 5,
    KL weight 0.2, on raw transitions)."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: int = 64, layers: int = 1, latent: int = 5):
        super().__init__()
        self.obs_dim, self.act_dim, self.latent = obs_dim, act_dim, latent
        self.enc = MLP(2 * obs_dim + act_dim + 1, 2 * latent, hidden=hidden, layers=layers)
        self.dec = MLP(obs_dim + act_dim + latent, 1 + obs_dim, hidden=hidden, layers=layers)

    def decode(self, s: torch.Tensor, a: torch.Tensor, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        out = self.dec(torch.cat([s, a, z], -1))
        return out[..., 0], s + out[..., 1:]

    def loss(self, s: torch.Tensor, a: torch.Tensor, r: torch.Tensor, s_next: torch.Tensor, generator: torch.Generator | None = None, kl_weight: float = 0.2) -> torch.Tensor:
        mean, logvar = self.enc(torch.cat([s, a, r[..., None], s_next], -1)).chunk(2, -1)
        z = mean + torch.randn(mean.shape, generator=generator).to(mean.device) * (0.5 * logvar).exp()
        r_hat, s_hat = self.decode(s, a, z)
        kl = -0.5 * (1 + logvar - mean.pow(2) - logvar.exp()).sum(-1).mean()
        return (r_hat - r).pow(2).mean() + (s_hat - s_next).pow(2).mean() + kl_weight * kl

    def sample(self, s: torch.Tensor, a: torch.Tensor, generator: torch.Generator | None = None, per_set: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
        """(r, s') for each (s, a) [..., dim] under a latent drawn from the prior; with `per_set`, one
        latent for each set along dim -2 (one task for the set's transitions)."""
        lead = (*s.shape[:-2], 1) if per_set else s.shape[:-1]
        z = torch.randn(*lead, self.latent, generator=generator).to(s.device)
        return self.decode(s, a, z.expand(*s.shape[:-1], self.latent))
