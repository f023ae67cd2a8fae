"""Task-oriented context (paper eq. 1): encoder E_phi, reward model R_psi, dynamics model P_omega.

Everything works in normalised units: states, actions and rewards are scaled by the shared
`TrajectoryNormalizers`. The encoder reads windows of h transitions (s, a, r, s'), embeds each
window with an MLP (3 hidden layers) and averages the embeddings over the windows it is given,
so the same encoder aggregates 1 window or 100. R and P are MLPs on (s, a, z); P predicts the
change of the normalised state.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

import torch
from torch import nn

from metadiffuser.nn.mlp import MLP

if TYPE_CHECKING:
    from metadiffuser.config import ContextConfig


class ContextEncoder(nn.Module):
    """E_phi: windows[B, N, h, D_tr] (normalised transitions) -> z[B, z_dim]."""

    def __init__(self, transition_dim: int, h: int, z_dim: int = 64, hidden: int = 128):
        super().__init__()
        self.transition_dim, self.h, self.z_dim = transition_dim, h, z_dim
        self.net = MLP(transition_dim * h, z_dim, hidden=hidden, layers=3)

    def forward(self, windows: torch.Tensor) -> torch.Tensor:
        if windows.dim() != 4 or windows.shape[2:] != (self.h, self.transition_dim):
            raise ValueError(
                f"context encoder expects windows [B, N, {self.h}, {self.transition_dim}], got {tuple(windows.shape)}"
            )
        B, N = windows.shape[:2]
        per_window = self.net(windows.reshape(B, N, -1))
        return per_window.mean(dim=1)


class RewardModel(nn.Module):
    """R_psi(s, a, z) -> normalised reward."""

    def __init__(self, obs_dim: int, act_dim: int, z_dim: int, hidden: int = 256, layers: int = 3):
        super().__init__()
        self.net = MLP(obs_dim + act_dim + z_dim, 1, hidden=hidden, layers=layers)

    def forward(self, s: torch.Tensor, a: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([s, a, z], dim=-1)).squeeze(-1)


class DynamicsModel(nn.Module):
    """P_omega(s, a, z) -> normalised next state (residual on the normalised state)."""

    def __init__(self, obs_dim: int, act_dim: int, z_dim: int, hidden: int = 256, layers: int = 3):
        super().__init__()
        self.net = MLP(obs_dim + act_dim + z_dim, obs_dim, hidden=hidden, layers=layers)

    def forward(self, s: torch.Tensor, a: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        return s + self.net(torch.cat([s, a, z], dim=-1))


def hidden_window_columns(hidden_obs: tuple[int, ...], obs_dim: int, act_dim: int) -> torch.Tensor:
    """The columns of a window row (s, a, r, s') that hold the observation dimensions `hidden_obs`,
    in s and in s'. Hiding a task-varying observation that does not define the task (Meta-World
    reach's resting puck) keeps E from naming training tasks by it (docs/results/metaworld.md)."""
    bad = [d for d in hidden_obs if not 0 <= d < obs_dim]
    if bad:
        raise ValueError(f"context.hidden_obs {bad} outside the {obs_dim} observation dimensions")
    cols = sorted({*hidden_obs, *(obs_dim + act_dim + 1 + d for d in hidden_obs)})
    return torch.tensor(cols, dtype=torch.long)


class ContextModel(nn.Module):
    """E, R and P trained together; R and P later serve as the dual guide's classifiers."""

    hidden_columns: torch.Tensor

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        h: int,
        z_dim: int = 64,
        enc_hidden: int = 128,
        model_hidden: int = 256,
        encoder: Callable[[int, int, int, int], nn.Module] | None = None,
        hidden_obs: tuple[int, ...] = (),
    ):
        """`encoder(row_dim, h, z_dim, hidden)` builds E (default: the paper's ContextEncoder; the
        method registry passes e.g. CORRO's); it maps windows [B, N, h, row_dim] to z [B, z_dim].
        `hidden_obs`: observation dimensions E does not see (config `context.hidden_obs`)."""
        super().__init__()
        self.obs_dim, self.act_dim, self.h, self.z_dim = obs_dim, act_dim, h, z_dim
        self.encoder = (encoder or ContextEncoder)(2 * obs_dim + act_dim + 1, h, z_dim, enc_hidden)
        self.reward = RewardModel(obs_dim, act_dim, z_dim, model_hidden)
        self.dynamics = DynamicsModel(obs_dim, act_dim, z_dim, model_hidden)
        # not persistent: checkpoints stay as they were; the config rebuilds it
        self.register_buffer("hidden_columns", hidden_window_columns(hidden_obs, obs_dim, act_dim), persistent=False)

    @classmethod
    def from_config(cls, c: ContextConfig, obs_dim: int, act_dim: int, encoder: Callable[[int, int, int, int], nn.Module] | None = None) -> ContextModel:
        """The model a ContextConfig `c` describes: the one place pretraining and loading build it."""
        return cls(obs_dim, act_dim, c.h, c.z_dim, c.enc_hidden, c.model_hidden, encoder, c.hidden_obs)

    def encode(self, windows: torch.Tensor) -> torch.Tensor:
        if len(self.hidden_columns):
            windows = windows.index_fill(-1, self.hidden_columns, 0.0)  # 0 = the data mean in normalised units
        return self.encoder(windows)

    def losses(self, windows: torch.Tensor, s: torch.Tensor, a: torch.Tensor, r: torch.Tensor, s_next: torch.Tensor) -> dict[str, torch.Tensor]:
        """Eq. 1 with Gaussian likelihoods of fixed variance (= MSE).

        windows[B, N, h, D] give z for each of B tasks; (s, a, r, s_next)[B, M, ...] are M other
        transitions of the same task, which z must explain.
        """
        return self.losses_from_z(self.encode(windows), s, a, r, s_next)

    def losses_from_z(self, z: torch.Tensor, s: torch.Tensor, a: torch.Tensor, r: torch.Tensor, s_next: torch.Tensor) -> dict[str, torch.Tensor]:
        """The R and P terms of eq. 1 for given contexts z[B, z_dim] (learned or ground truth)."""
        zz = z[:, None, :].expand(-1, s.shape[1], -1)
        r_loss = (self.reward(s, a, zz) - r).pow(2).mean()
        d_loss = (self.dynamics(s, a, zz) - s_next).pow(2).mean()
        return {"reward": r_loss, "dynamics": d_loss, "total": r_loss + d_loss}
